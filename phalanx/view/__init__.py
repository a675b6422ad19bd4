"""The browser cockpit (``phalanx view``): state from decoded messages, an HTTP server, the page.

No Zenoh here: :mod:`phalanx.runtime.view` subscribes and feeds :class:`live.LiveView`;
:mod:`replay` feeds the same page from a recording. See docs/VIEW.md.
"""
