"""The scenario's ``[network]`` section: per channel, how messages are delayed, lost, doubled and
reordered on their way from the publisher to its subscribers.

Four channels carry the control loop's traffic: ``scan`` (world -> agent K, ``scan/K``),
``command`` (agent K -> world, ``cmd/K``), ``operator`` (keeper -> agent K, ``op/K``) and
``telemetry`` (agent K -> recorder, ``telemetry/K``). Every key of a channel is a link of its
own (its own loss state and random stream). ``truth`` and ``world/meta`` are the experiment's
record, not the robots' network, and are never touched.

Absent, nothing is modelled and every run is what it was without the section.
"""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from phalanx.scenario.base import Spec

Probability = Annotated[float, Meta(ge=0, lt=1)]


class ChannelSpec(Spec, frozen=True):
    """One channel's link model, applied to every message its publisher sends.

    Each message is first lost or kept (independent ``loss``, then the Gilbert-Elliott burst
    state), then delayed by a draw from ``delay`` (at least 0), then doubled with ``duplicate``
    (the copy arrives right after it); a kept message never overtakes an earlier one on its key
    (a link keeps order, as Zenoh's TCP links do) unless ``reorder`` holds it back
    ``reorder_delay_s`` longer, past the ones sent after it.
    """

    delay: Annotated[
        Literal["constant", "uniform", "normal", "lognormal"],
        Meta(description="delay distribution: constant, uniform, normal (cut at 0) or lognormal"),
    ] = "constant"
    delay_s: Annotated[float, Meta(ge=0, le=60, description="mean delay (the delay, when constant)")] = 0.0
    delay_spread_s: Annotated[
        float,
        Meta(ge=0, le=60, description="uniform: half-width; normal and lognormal: standard deviation of the delay"),
    ] = 0.0
    loss: Annotated[
        Probability, Meta(description="probability that a message is lost, independently of the others")
    ] = 0.0
    burst_enter: Annotated[
        Probability, Meta(description="Gilbert-Elliott: probability per message that the link turns bad")
    ] = 0.0
    burst_exit: Annotated[
        float,
        Meta(gt=0, le=1, description="Gilbert-Elliott: probability per message that a bad link turns good again"),
    ] = 0.25
    burst_loss: Annotated[
        float, Meta(ge=0, le=1, description="Gilbert-Elliott: probability that a message is lost while the link is bad")
    ] = 1.0
    duplicate: Annotated[Probability, Meta(description="probability that a kept message arrives twice")] = 0.0
    reorder: Annotated[
        Probability,
        Meta(description="probability that a kept message is held back reorder_delay_s, letting later ones pass"),
    ] = 0.0
    reorder_delay_s: Annotated[float, Meta(ge=0, le=60, description="how long a reordered message is held back")] = 0.1

    @property
    def ideal(self) -> bool:
        """True if this channel delivers every message at once, in order, once."""
        return (
            self.delay_s == 0
            and self.delay_spread_s == 0
            and self.loss == 0
            and self.burst_enter == 0
            and self.duplicate == 0
            and self.reorder == 0
        )


CHANNELS = ("scan", "command", "operator", "telemetry")
"""The channels of :class:`NetworkSpec`, in the order their fields are declared."""

CHANNEL_OF_KIND = {"scan": "scan", "cmd": "command", "op": "operator", "telemetry": "telemetry"}
"""Key kind (:func:`phalanx.wire.keys.parse`) -> channel."""


class NetworkSpec(Spec, frozen=True):
    """``[network]``: one :class:`ChannelSpec` per channel (``[network.scan]``, ...), seeded."""

    seed: Annotated[int, Meta(ge=0, description="seeds the network's draws (default: the scenario's seed)")] | None = (
        None
    )
    scan: ChannelSpec = ChannelSpec()
    command: ChannelSpec = ChannelSpec()
    operator: ChannelSpec = ChannelSpec()
    telemetry: ChannelSpec = ChannelSpec()

    def channel(self, name: str) -> ChannelSpec:
        """The :class:`ChannelSpec` of channel ``name`` (one of :data:`CHANNELS`)."""
        spec: ChannelSpec = getattr(self, name)
        return spec

    @property
    def ideal(self) -> bool:
        """True if no channel changes anything (an all-zero section)."""
        return all(self.channel(c).ideal for c in CHANNELS)
