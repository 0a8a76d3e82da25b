"""The bus runtime over real Zenoh on loopback: typed delivery, newest-only, rejects, shutdown."""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from schemas import CameraIntrinsics, Frame, Header, Setpoint, SetpointMode, encode, keys
from services.runtime import Bus, lockstep_behind, lockstep_instant_ns, zenoh_config
from tests.conftest import Router, wait_alive


def _frame(stamp_ns: int, seq: int, session_id: int = 77) -> Frame:
    img = np.full((4, 6, 3), stamp_ns % 255, np.uint8)
    return Frame.from_image(Header(vehicle="test1", session_id=session_id, seq=seq,
                                   stamp_ns=stamp_ns), img, CameraIntrinsics.from_hfov(6, 4, 2.0))


def test_typed_delivery_rejects_and_newest_only(router: Router, peer: zenoh.Session) -> None:
    settings = router.bus_settings()
    with zenoh.open(zenoh_config(settings)) as session, Bus(session, settings, "probe") as bus:
        bus.subscribe(keys.FRAME, Frame, depth=1)
        setpoints = bus.subscribe(keys.SETPOINT, Setpoint, depth=8)
        bus.announce()
        wait_alive(peer, router.vehicle, "probe")
        frame_key = keys.stream_key(router.vehicle, keys.FRAME)
        sp_key = keys.stream_key(router.vehicle, keys.SETPOINT)
        # Garbage first, then a valid setpoint: the garbage is counted, the setpoint arrives.
        peer.put(sp_key, b"\x00garbage")
        sp = Setpoint(header=Header(vehicle="test1", session_id=5, seq=1,
                                    stamp_ns=time.time_ns()), mode=SetpointMode.HOLD)
        peer.put(sp_key, encode(sp))
        got = bus.receive(timeout_s=10)
        assert got is not None and got.subscription is setpoints
        assert got.message == sp
        assert bus.counters.rejected == 1
        assert bus.counters.detail["rejected:controller/setpoint:malformed"] == 1
        # A valid frame, then garbage, a replay of it and a frame stamped 2**62 ns: none of the
        # bad ones displaces the good frame from the newest-only slot; each is counted.
        now = time.time_ns()
        good = _frame(now, seq=2)
        peer.put(frame_key, encode(_frame(now - 1, seq=1)))
        peer.put(frame_key, encode(good))
        peer.put(frame_key, b"\x81\xa1vgarbage")
        peer.put(frame_key, encode(good))  # replay (same seq)
        peer.put(frame_key, encode(_frame(2**62, seq=3)))  # time jump
        peer.put(frame_key, encode(_frame(now, seq=9, session_id=78)))  # another publisher
        last = Setpoint(header=Header(vehicle="test1", session_id=5, seq=2, stamp_ns=now),
                        mode=SetpointMode.HOLD)
        peer.put(sp_key, encode(last))  # sent after all of the above
        # Delivery runs on Zenoh's threads; receiving before the good frame has arrived would
        # hand out the seq-1 frame. One publisher's samples arrive in order, so the last frame's
        # rejection being counted means every frame is in (polled, not slept).
        deadline = time.monotonic() + 10
        while (bus.counters.detail.get("rejected:camera/frame:foreign_session", 0) < 1
               and time.monotonic() < deadline):
            time.sleep(0.01)
        seen = []
        while (got := bus.receive(timeout_s=10)) is not None and got.message != last:
            seen.append(got.message)
        assert got is not None
        assert seen == [good]
        d = bus.counters.detail
        assert (d["rejected:camera/frame:malformed"], d["rejected:camera/frame:replay"],
                d["rejected:camera/frame:time_jump"],
                d["rejected:camera/frame:foreign_session"]) == (1, 1, 1, 1)
        assert bus.counters.dropped == 1  # the seq-1 frame, displaced by the good one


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


def test_congestion_control_setting_reaches_every_publisher(router: Router) -> None:
    """Lockstep runs block on a full send queue; flight drops (Zenoh's default)."""
    for name, expected in (("drop", zenoh.CongestionControl.DROP),
                           ("block", zenoh.CongestionControl.BLOCK)):
        settings = router.bus_settings(zenoh_congestion_control=name)
        with zenoh.open(zenoh_config(settings)) as session, \
                Bus(session, settings, f"probe_{name}") as bus:
            pub = bus.publisher(keys.SETPOINT, Setpoint)
            assert pub._pub.congestion_control == expected


def test_lockstep_instant_waits_for_the_frames_tick() -> None:
    """Frame at 8.05 s, jittered +1 ms or -1 ms; the sim's clock still at the frame before
    (8.00 s), then at its tick (8.05 s). Hand values: the instant is min(stamp, clock)."""
    ms = 1_000_000
    assert lockstep_instant_ns(8000 * ms, 8051 * ms) is None  # its tick has not come
    assert lockstep_instant_ns(8050 * ms, 8051 * ms) == 8050 * ms
    assert lockstep_instant_ns(8050 * ms, 8049 * ms) == 8049 * ms
    # the telemetry of 8.00 s is behind the frame; that of 8.05 s is its own
    assert lockstep_behind(8000 * ms, 8050 * ms, 8051 * ms)
    assert not lockstep_behind(8050 * ms, 8050 * ms, 8051 * ms)
    assert lockstep_behind(8050 * ms, 8000 * ms, 8051 * ms)  # tick not come: wait anyway
    assert lockstep_behind(None, 8050 * ms, 8051 * ms)
