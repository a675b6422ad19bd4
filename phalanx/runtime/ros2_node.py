"""A ROS 2 node on a Zenoh session, as rmw_zenoh makes one (:mod:`phalanx.ros2.graph`).

:class:`Ros2Node` declares the node's liveliness token; :meth:`Ros2Node.publisher` a publisher
with its token, sending CDR with rmw_zenoh's attachment (sequence number, source timestamp,
GID); :meth:`Ros2Node.subscription` a subscriber with its token, handing ``(key, payload)`` to a
handler on Zenoh's thread. With ``key_format = "bridge"`` (zenoh-bridge-ros2dds) the keys are
the bare topic names and nothing else is declared: the bridge announces its own DDS endpoints.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator

import zenoh

from phalanx.ros2 import graph
from phalanx.ros2.messages import dds_type, type_hash
from phalanx.wire.transport import Handler


class Ros2Publisher:
    """One ROS 2 publisher: :meth:`put` sends CDR bytes with the attachment."""

    def __init__(self, publisher: zenoh.Publisher, gid: bytes, attach: bool, wall_ns: Callable[[], int]):
        self._publisher = publisher
        self._gid = gid
        self._attach = attach
        self._wall_ns = wall_ns
        self.seq = 0

    def put(self, payload: bytes) -> None:
        self.seq += 1
        if self._attach:
            attachment = graph.Attachment(self.seq, self._wall_ns(), self._gid).encode()
            self._publisher.put(payload, attachment=attachment)
        else:
            self._publisher.put(payload)


class Ros2Node:
    """Node ``name`` in ``namespace`` (``""`` for the root) of ROS 2 domain ``domain_id``.

    ``ids``: where node and entity ids come from; nodes sharing a session share one counter
    (ids are unique per session, as rmw_zenoh's are per context)."""

    def __init__(
        self,
        session: zenoh.Session,
        domain_id: int,
        namespace: str,
        name: str,
        *,
        key_format: str = "rmw_zenoh",
        ids: Iterator[int] | None = None,
        wall_ns: Callable[[], int] = time.time_ns,
    ):
        self.session = session
        self.domain_id = domain_id
        self.key_format = key_format
        self._ids = itertools.count() if ids is None else ids
        self.name = graph.NodeName(domain_id, str(session.zid()), next(self._ids), namespace, name)
        self._wall_ns = wall_ns
        self._declared: list[zenoh.LivelinessToken | zenoh.Publisher | zenoh.Subscriber] = []
        self.tokens: list[str] = []
        if self._graph:
            self._token(self.name.token())

    @property
    def _graph(self) -> bool:
        return self.key_format == "rmw_zenoh"

    def _token(self, key: str) -> None:
        self._declared.append(self.session.liveliness().declare_token(key))
        self.tokens.append(key)

    def key(self, topic: str, typename: str) -> str:
        """The data key of ``topic`` carrying ``typename``."""
        return graph.topic_key(self.domain_id, topic, dds_type(typename), type_hash(typename), self.key_format)

    def _endpoint(self, kind: str, topic: str, typename: str, qos: str) -> str:
        entity = next(self._ids)
        token = self.name.endpoint_token(entity, kind, topic, dds_type(typename), type_hash(typename), qos)
        if self._graph:
            self._token(token)
        return token

    def publisher(self, topic: str, typename: str, qos: str, *, reliable: bool = True) -> Ros2Publisher:
        """A keep-last publisher: a congested link drops (never blocks the loop), as rmw_zenoh's
        keep-last publishers do; ``reliable`` maps to Zenoh's reliability."""
        token = self._endpoint(graph.PUBLISHER, topic, typename, qos)
        pub = self.session.declare_publisher(
            self.key(topic, typename),
            encoding=zenoh.Encoding.APPLICATION_CDR,
            congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
        )
        self._declared.append(pub)
        return Ros2Publisher(pub, graph.gid(token), self._graph, self._wall_ns)

    def subscription(self, topic: str, typename: str, qos: str, handler: Handler) -> str:
        """Subscribe ``topic``; ``handler(key, payload)`` for every sample. Returns the data key."""
        self._endpoint(graph.SUBSCRIPTION, topic, typename, qos)
        key = self.key(topic, typename)

        def on_sample(sample: zenoh.Sample) -> None:
            handler(str(sample.key_expr), sample.payload.to_bytes())

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        return key

    def close(self) -> None:
        """Undeclare everything, newest first (the tokens go last, as the entities' end)."""
        for item in reversed(self._declared):
            try:
                item.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()
