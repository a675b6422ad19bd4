"""How a ROS 2 node appears on Zenoh: rmw_zenoh's key expressions, liveliness tokens and
attachments (rmw_zenoh_cpp 0.6 and later: Jazzy, Kilted, Rolling), and zenoh-bridge-ros2dds's
plain keys. Strings and bytes only; the session that declares them is in
:mod:`phalanx.runtime.ros2_node`.

- A topic's data key is ``<domain>/<name without the leading />/<DDS type>/<type hash>``:
  ``0/robot1/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1...``. With the bridge's format
  it is ``<name without the leading />`` alone (``robot1/scan``), payload the same CDR.
- Every entity declares a liveliness token ``@ros2_lv/<domain>/<session zid>/<node id>/<entity
  id>/<kind>/<enclave>/<namespace>/<node name>`` (kind ``NN`` a node, ``MP`` a publisher, ``MS`` a
  subscription), an endpoint's followed by ``/<topic>/<DDS type>/<type hash>/<QoS>``; in names
  ``/`` is written ``%`` and an empty namespace is ``%``. ``ros2 node list`` and ``ros2 topic
  list`` read these.
- The QoS chunk is ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan
  s>,<ns>:<liveliness>,<lease s>,<ns>``, a field left empty where it is the default (reliable,
  volatile, keep last, infinite); the depth is always written: ``::,10:,:,:,,``.
- Every sample carries a 33-byte attachment: the publisher's sequence number (int64 LE, from 1),
  the source timestamp (int64 LE, ns since the Unix epoch), then the publisher's GID as a
  sequence: its length (``0x10``, one LEB128 byte) and 16 bytes. The GID is the XXH3-128 hash
  of the publisher's liveliness key expression, low 64 bits first (each little-endian).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import xxhash

ADMIN_SPACE = "@ros2_lv"
NODE = "NN"
PUBLISHER = "MP"
SUBSCRIPTION = "MS"

RELIABILITY = {"reliable": 1, "best_effort": 2}
DURABILITY = {"transient_local": 1, "volatile": 2}
DEFAULT_RELIABILITY = "reliable"
DEFAULT_DURABILITY = "volatile"

ATTACHMENT_BYTES = 33
GID_BYTES = 16


def mangle(name: str) -> str:
    """A ROS name in a key chunk: ``/`` as ``%``; the empty name (the root namespace) is ``%``."""
    return name.replace("/", "%") if name else "%"


def qos_chunk(reliability: str = "reliable", durability: str = "volatile", depth: int = 10) -> str:
    """The liveliness token's QoS chunk of a keep-last endpoint."""
    rel = "" if reliability == DEFAULT_RELIABILITY else str(RELIABILITY[reliability])
    dur = "" if durability == DEFAULT_DURABILITY else str(DURABILITY[durability])
    return f"{rel}:{dur}:,{depth}:,:,:,,"


def topic_key(domain_id: int, topic: str, dds_type_name: str, type_hash: str, key_format: str = "rmw_zenoh") -> str:
    """The data key of ``topic`` (a fully qualified name such as ``/robot1/scan``)."""
    name = topic.strip("/")
    if key_format == "bridge":
        return name
    return f"{domain_id}/{name}/{dds_type_name}/{type_hash}"


@dataclass(frozen=True)
class NodeName:
    """A ROS 2 node: ``namespace`` (``""`` or ``/lab``), ``name``, in ``domain_id``, hosted by
    the Zenoh session ``zid`` (its id as Zenoh prints it), ``node_id`` within that session."""

    domain_id: int
    zid: str
    node_id: int
    namespace: str
    name: str

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{kind}/%/"
            f"{mangle(self.namespace)}/{mangle(self.name)}"
        )

    def token(self) -> str:
        """The node's liveliness token (entity id = node id)."""
        return self._prefix(self.node_id, NODE)

    def endpoint_token(
        self, entity_id: int, kind: str, topic: str, dds_type_name: str, type_hash: str, qos: str
    ) -> str:
        """A publisher's (``MP``) or subscription's (``MS``) liveliness token."""
        return f"{self._prefix(entity_id, kind)}/{mangle(topic)}/{dds_type_name}/{type_hash}/{qos}"


def node_tokens(domain_id: int, namespace: str, name: str) -> str:
    """What matches every token of node ``name`` in ``namespace`` (any session): for an ACL."""
    return f"{ADMIN_SPACE}/{domain_id}/*/*/*/*/%/{mangle(namespace)}/{mangle(name)}/**"


def gid(token: str) -> bytes:
    """An entity's GID: XXH3-128 of its liveliness token, low 64 bits then high, little-endian."""
    h = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", h & 0xFFFF_FFFF_FFFF_FFFF, h >> 64)


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to a sample: ``seq`` (from 1), ``source_timestamp_ns`` [ns since
    the Unix epoch], the publisher's 16-byte ``gid``."""

    seq: int
    source_timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_BYTES:
            raise ValueError(f"a GID is {GID_BYTES} bytes, got {len(self.gid)}")
        return struct.pack("<qqB", self.seq, self.source_timestamp_ns, GID_BYTES) + self.gid


def parse_attachment(data: bytes | None) -> Attachment | None:
    """The attachment in ``data``, or ``None`` when there is none or it is not rmw_zenoh's."""
    if data is None or len(data) != ATTACHMENT_BYTES or data[16] != GID_BYTES:
        return None
    seq, ts = struct.unpack_from("<qq", data)
    return Attachment(seq, ts, bytes(data[17:]))
