"""Where an agent's scans come from and where its velocity goes: the agent's I/O port.

Perception, the controller and the estimators are the same objects whatever the port; a port
converts at the edge, from the device's scan to :class:`phalanx.agents.inputs.LidarSweep` and
from :class:`phalanx.wire.messages.VelocityCommand` to the device's command. Three ports, chosen
by ``[port] kind`` in the scenario (so in each agent's config):

- ``world``: :class:`WorldPort`, the Phalanx world server's ``scan/K`` and ``cmd/K`` on the
  agent's transport (what ``phalanx sim`` and ``phalanx up`` always did);
- ``ros2``: :class:`phalanx.runtime.ros2_port.Ros2Port`, ``sensor_msgs/msg/LaserScan`` in and
  ``geometry_msgs/msg/Twist`` out over rmw_zenoh (it speaks Zenoh, so it lives in ``runtime``);
- ``serial``: :class:`phalanx.runtime.serial_port.SerialPort`, an RPLIDAR and a motor
  controller on serial lines (pyserial I/O, so it lives in ``runtime`` too).

A port reports the state of each of its device links (:data:`~phalanx.agents.inputs.LINK_OK`,
``waiting``, ``lost``); the agent stops the robot while one is lost and says so in telemetry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from phalanx import roles
from phalanx.agents.inputs import ScanInput, scan_input
from phalanx.clock import Clock
from phalanx.wire import keys
from phalanx.wire.codec import DropStats, decoder_for_kind, encode
from phalanx.wire.messages import RangeBearing, Scan, VelocityCommand
from phalanx.wire.transport import NewestSample, Transport


@dataclass(frozen=True, eq=False)
class PortScan:
    """One scan a port delivered: the agent's view of it, when it arrived [s; the agent's clock],
    and ``source``, the name it is counted under in ``Telemetry.received`` (``scan/3``)."""

    scan: ScanInput
    arrived: float
    source: str


class AgentPort(Protocol):
    """An agent's scan input and velocity output. ``take_scan`` and ``send`` run on the agent's
    loop thread; a port's own threads (Zenoh's handlers, a serial reader) only fill inboxes."""

    kind: str
    """``world``, ``ros2`` or ``serial``."""

    dropped: int
    """Scans dropped so far as malformed (counted into the agent's ``dropped``)."""

    def take_scan(self) -> PortScan | None:
        """The newest scan since the last call, or ``None``."""
        ...

    def send(self, cmd: VelocityCommand) -> None:
        """Send one velocity command [m/s; body frame] to the robot's base."""
        ...

    def links(self) -> dict[str, str]:
        """The state of each device link (empty for a port with no device of its own)."""
        ...

    def close(self) -> None:
        """Stop the port's own threads and release its devices (the base is told to stop first)."""
        ...


class WorldPort:
    """The Phalanx world server's robot: ``scan/K`` in, ``cmd/K`` out, over ``transport``."""

    kind = "world"

    def __init__(self, transport: Transport, fleet: str, robot: int, clock: Clock, drops: DropStats | None = None):
        self.transport = transport
        self.robot = robot
        self.dropped = 0
        self._decoder = decoder_for_kind("scan", fleet, stats=drops)
        self._source = keys.suffix("scan", robot)
        self._cmd_key = keys.cmd(fleet, robot)
        self._scans = NewestSample(clock.now)
        # the agent's scan, as the role table declares it (its op/K is the agent loop's)
        roles.subscribe(roles.AGENT, transport, fleet, {"scan": self._scans.put}, robot=robot, elsewhere=("op",))

    def take_scan(self) -> PortScan | None:
        sample = self._scans.take()
        if sample is None:
            return None
        key, payload, arrived = sample
        msg = self._decoder.decode(key, payload)
        if not isinstance(msg, (Scan, RangeBearing)):
            self.dropped += 1
            return None
        return PortScan(scan_input(msg), arrived, self._source)

    def send(self, cmd: VelocityCommand) -> None:
        self.transport.publish(self._cmd_key, encode(cmd))

    def links(self) -> dict[str, str]:
        return {}

    def close(self) -> None:
        pass
