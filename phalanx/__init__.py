"""Phalanx: fully distributed multi-robot formation control with online sensor self-calibration."""

__version__ = "0.1.0"

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"
"""Every Phalanx process's log line: time, logger, level, message (on stderr)."""
