"""``padland view``: the live bus in Foxglove, checked by a client speaking its WebSocket protocol.

The client receives the server's channel advertisements (the recording's channels and schemas),
subscribes and gets the bus message back as JSON.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time

from websockets.sync.client import connect

from schemas import Header, Observation, keys
from tests.conftest import REPO, free_port, put

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 1  # binary opcode of a message on a subscribed channel


def _observation(vehicle: str, stamp_ns: int) -> Observation:
    return Observation(header=Header(vehicle=vehicle, stamp_ns=stamp_ns), valid=True,
                       detector="sift", image_width_px=640, image_height_px=480, matches=40,
                       inliers=30, centroid_px=(320.0, 240.0), width_px=100.0, height_px=100.0,
                       theta_rad=0.1, corners_px=((270.0, 190.0), (370.0, 190.0),
                                                  (370.0, 290.0), (270.0, 290.0)))


def test_view_serves_the_recordings_channels_live(router, peer) -> None:
    port = free_port()
    view = subprocess.Popen([sys.executable, "-m", "services.cli", "view", "--port", str(port)],
                            cwd=REPO, env=router.env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        assert view.stdout is not None
        for line in view.stdout:  # the server says when it listens
            if "open ws://" in line:
                break
        key = keys.stream_key(router.vehicle, keys.OBSERVATION)
        channels: dict[str, dict] = {}
        with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS,
                     open_timeout=30) as ws:
            deadline = time.monotonic() + 30
            stamp = 0
            while (key not in channels or f"{key}/annotations" not in channels) \
                    and time.monotonic() < deadline:
                stamp += 1
                put(peer, router.vehicle, keys.OBSERVATION, _observation(router.vehicle, stamp))
                try:
                    msg = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(msg, str):
                    data = json.loads(msg)
                    if data.get("op") == "advertise":
                        channels.update({c["topic"]: c for c in data["channels"]})
            assert channels[key]["schemaName"] == "padland.Observation"
            assert channels[key]["encoding"] == "json"
            assert channels[f"{key}/annotations"]["schemaName"] == "foxglove.ImageAnnotations"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 7, "channelId": channels[key]["id"]}]}))
            got = None
            while got is None and time.monotonic() < deadline:
                stamp += 1
                put(peer, router.vehicle, keys.OBSERVATION, _observation(router.vehicle, stamp))
                try:
                    msg = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(msg, bytes) and msg[0] == OP_MESSAGE_DATA:
                    (sub_id,) = struct.unpack_from("<I", msg, 1)
                    assert sub_id == 7
                    got = json.loads(msg[1 + 4 + 8:])  # opcode, subscription id, log time
        assert got is not None, "no message on the subscribed channel"
        assert got["valid"] is True and got["centroid_px"] == [320.0, 240.0]
        assert got["header"]["stamp_ns"] > 0
    finally:
        view.terminate()
        out, _ = view.communicate(timeout=30)
    assert view.returncode == 0, out
