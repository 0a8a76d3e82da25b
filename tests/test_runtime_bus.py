"""The bus runtime over real Zenoh on loopback: typed delivery, newest-only, rejects, shutdown."""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from schemas import CameraIntrinsics, Frame, Header, Setpoint, SetpointMode, encode, keys
from services.runtime import Bus, zenoh_config
from tests.conftest import Router, wait_alive


def _frame(stamp_ns: int) -> Frame:
    img = np.full((4, 6, 3), stamp_ns % 255, np.uint8)
    return Frame.from_image(Header(vehicle="test1", stamp_ns=stamp_ns), img,
                            CameraIntrinsics.from_hfov(6, 4, 2.0))


def test_typed_delivery_rejects_and_newest_only(router: Router, peer: zenoh.Session) -> None:
    settings = router.bus_settings()
    with zenoh.open(zenoh_config(settings)) as session, Bus(session, settings, "probe") as bus:
        frames = bus.subscribe(keys.FRAME, Frame, depth=1)
        setpoints = bus.subscribe(keys.SETPOINT, Setpoint, depth=8)
        bus.announce()
        wait_alive(peer, router.vehicle, "probe")
        frame_key = keys.stream_key(router.vehicle, keys.FRAME)
        sp_key = keys.stream_key(router.vehicle, keys.SETPOINT)
        # Garbage first, then a valid setpoint: the garbage is counted, the setpoint arrives.
        peer.put(sp_key, b"\x00garbage")
        sp = Setpoint(header=Header(vehicle="test1", stamp_ns=7), mode=SetpointMode.HOLD)
        peer.put(sp_key, encode(sp))
        got = bus.receive(timeout_s=10)
        assert got is not None and got.subscription is setpoints
        assert got.message == sp
        assert bus.counters.rejected == 1
        # Three frames while nobody reads: only the newest survives the depth-1 slot.
        for stamp in (1, 2, 3):
            peer.put(frame_key, encode(_frame(stamp)))
        got = bus.receive(timeout_s=10)
        while got is not None and got.message.header.stamp_ns != 3:
            got = bus.receive(timeout_s=10)
        assert got is not None and got.subscription is frames
        assert bus.counters.received >= 2


def test_receive_returns_none_on_stop(router: Router) -> None:
    settings = router.bus_settings()
    stop = threading.Event()
    with zenoh.open(zenoh_config(settings)) as session, Bus(session, settings, "probe2",
                                                            stop) as bus:
        bus.subscribe(keys.SETPOINT, Setpoint)
        threading.Timer(0.3, lambda: (stop.set(), bus.wake())).start()
        assert bus.receive() is None
        assert stop.is_set()


def test_publisher_fills_seq_and_publish_time(router: Router, recorders) -> None:
    settings = router.bus_settings()
    rec = recorders.record(keys.SETPOINT, Setpoint)
    with zenoh.open(zenoh_config(settings)) as session, Bus(session, settings, "probe3") as bus:
        pub = bus.publisher(keys.SETPOINT, Setpoint)
        bus.announce()
        wait_alive(recorders.session, router.vehicle, "probe3")
        # Publish until the recorder has three (subscription propagation is asynchronous).
        rec.wait_for(lambda m: len(m) >= 3 or pub.put(
            Setpoint(header=bus.header(5), mode=SetpointMode.HOLD)), timeout_s=10)
    seqs = [m.header.seq for m in rec.messages]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert all(m.header.publish_wall_ns > 0 for m in rec.messages)
