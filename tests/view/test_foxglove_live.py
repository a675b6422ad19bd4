"""``phalanx view --foxglove``: a WebSocket client (Foxglove's protocol) receives the channels live."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from phalanx.scenario.examples import default_scenario_path
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import scenario_to_json
from phalanx.wire.messages import Truth, WorldMeta, pack_f32
from tests.runtime.helpers import free_port

ws_client = pytest.importorskip("websockets.sync.client")
pytest.importorskip("google.protobuf")
from tests.recording.test_foxglove import parser  # noqa: E402


def test_a_websocket_client_is_advertised_the_channels_and_receives_frame_transforms():
    from phalanx.view.foxglove_live import FoxgloveLive

    s = load_scenario(default_scenario_path())
    fox = FoxgloveLive(s.fleet, "127.0.0.1", free_port())
    pos = s.shape_positions()

    def truth(k: int) -> Truth:
        return Truth(
            stamp=0.05 * k,
            positions=pack_f32((pos + [0.01 * k, 0.0]).ravel()),
            headings=pack_f32(np.zeros(s.n)),
            velocities=pack_f32(np.zeros(2 * s.n)),
        )

    try:
        fox.receive(WorldMeta(fleet=s.fleet, stamp=0.0, sensor=s.sensor, scenario_json=scenario_to_json(s)))
        fox.receive(truth(0))
        with ws_client.connect(f"ws://127.0.0.1:{fox.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5) as ws:
            channels: dict[str, dict] = {}
            deadline = time.monotonic() + 30
            while "/phalanx/paper/tf" not in channels and time.monotonic() < deadline:
                m = json.loads(ws.recv(timeout=5))
                if m["op"] == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
            tf = channels["/phalanx/paper/tf"]
            assert (tf["encoding"], tf["schemaName"]) == ("protobuf", "foxglove.FrameTransforms")
            assert {"/phalanx/paper/poses", "/phalanx/paper/formation", "/phalanx/paper/log"} <= set(channels)
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": tf["id"]}]}))
            # the truth again until the subscription is in place and its message comes (bounded)
            got = None
            deadline = time.monotonic() + 30
            while got is None and time.monotonic() < deadline:
                fox.receive(truth(3))
                try:
                    m = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(m, bytes) and m[0] == 0x01 and int.from_bytes(m[1:5], "little") == 7:
                    got = m[13:]  # opcode, subscription id (4), log time (8), payload
            assert got is not None, "no message on the subscribed tf channel within 30 s"
        import base64

        cls = parser("foxglove.FrameTransforms", base64.b64decode(tf["schema"]))
        msg = cls.FromString(got)
        assert msg.transforms[0].translation.x == pytest.approx(pos[0][0] + 0.03, abs=1e-6)
    finally:
        fox.close()
