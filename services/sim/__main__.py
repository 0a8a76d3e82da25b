"""Sim shell: ``python -m services.sim [--config FILE]``; see the package docstring."""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
import time

import zenoh
from pymavlink.dialects.v20.common import MAVLINK_MSG_ID_LOCAL_POSITION_NED as LOCAL_POSITION_NED_ID

from schemas import Clock, Frame, GroundTruth, keys
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.runtime import (
    Bus,
    BusSettings,
    open_session,
    start_service,
)
from services.sim.mavlink_link import LinkError, MavlinkLink, wait_readable
from services.sim.px4 import Px4Params
from services.sim.px4_streams import NORMAL_RATES_HZ, LinkStreams
from services.sim.scenario import build_world as scenario_world
from services.sim.settings import SimSettings
from services.sim.world import World

EXIT_CONFIG_ERROR = 2
POLL_SLICE_S = 0.1  # [s] wall; longest MAVLink wait before re-checking stop and deadlines
STREAM_STEP_S = 0.01  # [s] sim; streams are produced on this grid (ATTITUDE at PX4's 100 Hz)
log = logging.getLogger("padland.sim")


class SimTime:
    """The sim's own clock (it is the clock source), in the shape of a bus clock."""

    ticked = True  # the clock source: its time is the time

    def __init__(self) -> None:
        self.ns = 0

    def now_ns(self) -> int:
        """Sim time [ns]."""
        return self.ns

    def close(self) -> None:
        """Nothing to release."""


def build_world(s: SimSettings, pad_image) -> World:  # noqa: ANN001 (BGR uint8 array)
    """The world the settings' scenario describes, seeded with ``s.seed``."""
    px4 = Px4Params(s.com_of_loss_t_s, s.com_disarm_land_s, s.com_disarm_prflt_s,
                    s.takeoff_speed_mps, s.land_speed_mps, s.takeoff_alt_m,
                    home_lat_deg=s.home_lat_deg, home_lon_deg=s.home_lon_deg,
                    home_alt_amsl_m=s.home_alt_amsl_m, position_rate_hz=s.position_rate_hz,
                    estimator_ready_s=s.estimator_ready_s, rtl_return_alt_m=s.rtl_return_alt_m,
                    rtl_descend_alt_m=s.rtl_descend_alt_m)
    return scenario_world(s.world_scenario(), pad_image, s.seed, px4)


def main() -> int:
    """Simulate until SIGINT/SIGTERM."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--pad", metavar="PATH", help="pad image (default: the bundled pad.png)")
    known, rest = pre.parse_known_args()
    if known.pad is not None:
        os.environ["PADLAND_SIM_PAD_PATH"] = known.pad
    settings, bus_settings, log, stop = start_service("sim", SimSettings, rest)
    try:
        pad = load_pad(settings.pad_path or DEFAULT_PAD_PATH)
        link = MavlinkLink(settings.mavlink_connection)
        gcs_link = MavlinkLink(settings.gcs_connection) if settings.gcs_connection else None
    except (FileNotFoundError, ValueError, LinkError) as exc:
        print(f"sim: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    world = build_world(settings, pad)
    log.info("scenario %s", settings.world_scenario())
    if settings.pose_source == "px4_sih":
        link.close()
        if gcs_link is not None:
            gcs_link.close()
        from services.sim.camera_only import run_camera_only

        try:
            hil = MavlinkLink(settings.hil_state_connection)
        except LinkError as exc:
            print(f"sim: {exc}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
        with hil, open_session(bus_settings) as session:
            return run_camera_only(session, bus_settings, settings, world, hil, stop)
    try:
        with link, open_session(bus_settings) as session:
            return run(session, bus_settings, settings, world, link, stop, gcs_link)
    finally:
        if gcs_link is not None:
            gcs_link.close()


def run(session: zenoh.Session, bus_settings: BusSettings, settings: SimSettings, world: World,
        link: MavlinkLink, stop: threading.Event, gcs_link: MavlinkLink | None = None) -> int:
    """The sim loop (never reads env or argv); returns the exit status.

    ``link`` is PX4 SITL's offboard-API link (onboard-mode streams, 14540), ``gcs_link`` its GCS
    link (normal-mode streams, 14550); each has its own streams, rates and STATUSTEXT policy.

    Lockstep (``settings.lockstep``) engages only with padland's own gateway: it asks with a
    NAMED_VALUE_INT ``PADLAND_LS`` = 1 on the offboard link (the stand-in answers in kind); from
    its first setpoint after that, each frame waits (up to ``lockstep_timeout_s``) for that
    gateway's setpoint stamped with the frame's ``time_boot_ms``. Any other client, on either
    link, never engages it and always gets real time until then.
    """
    sim_time = SimTime()
    # The sim is the clock source: its stamps and status carry its own time.
    with Bus(session, bus_settings, "sim", stop, clock=sim_time) as bus:
        clocks = bus.publisher(keys.SIM_CLOCK, Clock)
        frames = bus.publisher(keys.FRAME, Frame)
        truths = bus.publisher(keys.GROUND_TRUTH, GroundTruth)
        intrinsics, px4 = world.intrinsics, world.px4
        px4.lockstep_available = settings.lockstep
        links: list[tuple[MavlinkLink, LinkStreams]] = [(link, px4.streams)]
        if gcs_link is not None:
            links.append((gcs_link, px4.new_link("gcs", NORMAL_RATES_HZ)))
        detail = bus.counters.detail
        detail.update(frames=0, frames_dropped=0, lockstep_timeouts=0, lockstep_engaged=0,
                      lockstep_waiting_ms=-1, mavlink_in=0, mavlink_out=0, mavlink_bad=0,
                      flight_mode=px4.flight_mode.value, **px4.counters)
        bus.announce()
        period_ns = settings.period_ms * 1_000_000
        k, wall_deadline = 0, time.monotonic()

        lock = {"peer": None, "engaged": False, "first_frame": False}

        def serve(wait_s: float) -> list:
            """Answer what arrived on every link; returns the peer's setpoints' time_boot_ms."""
            if wait_s > 0 and not any(lk.pending for lk, _ in links):
                wait_readable([lk for lk, _ in links], wait_s)
            answered = []
            for lk, streams in links:
                for msg in lk.poll(0.0):
                    lk.send(px4.handle(msg, px4.time_s, streams))
                    if (lk is link and msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                            and (msg.get_srcSystem(), msg.get_srcComponent()) == lock["peer"]):
                        answered.append(msg.time_boot_ms)
            if px4.lockstep_peer != lock["peer"]:
                lock["peer"], lock["engaged"] = px4.lockstep_peer, False
                if lock["peer"] is None:
                    log.info("lockstep released by the gateway: real time")
                else:
                    log.info("lockstep handshake from padland gateway %d/%d on %s%s",
                             *lock["peer"], link.connection,
                             "" if settings.lockstep else " ignored (lockstep is off)")
            if lock["peer"] is not None and answered and not lock["engaged"] \
                    and settings.lockstep:
                lock["engaged"] = lock["first_frame"] = True
                log.info("lockstep engaged: each frame waits for the gateway's setpoint")
            return answered

        def advance(t_target_s: float, held: list | None = None) -> None:
            """Integrate to ``t_target_s`` on the stream grid, sending what falls due.

            With ``held``, what falls due is kept there as (link, messages) instead, to be sent
            when the time it belongs to comes (a frame rendered ahead).
            """
            while px4.time_s < t_target_s - 1e-9:
                step_s = min(t_target_s, (math.floor(px4.time_s / STREAM_STEP_S + 1e-6) + 1)
                             * STREAM_STEP_S)
                world.advance_to(step_s)
                for lk, streams in links:
                    out = streams.due(step_s, px4.build, px4.texts)
                    if held is None:
                        lk.send(out)
                    elif out:
                        held.append((lk, out))

        def shoot(t_ns: int) -> tuple[Frame | None, GroundTruth]:
            """The frame (None: dropped) and its truth, at the world's current time ``t_ns``."""
            shot = world.shoot(t_ns)
            # Stamped as it is published (schemas: ``source_wall_ns``), after its render: the
            # latencies measured from it are the pipeline's, as a camera driver's frame would be.
            wall_ns = time.time_ns()
            frame = None if shot.image is None else Frame.from_image(
                bus.header(shot.stamp_ns, wall_ns), shot.image, intrinsics, settings.jpeg_quality)
            return frame, world.ground_truth(bus.header(shot.stamp_ns, wall_ns))

        # Render ahead (settings.lockstep_render_ahead): frame k+1 is integrated to and rendered
        # while the pipeline works on frame k. Sound only if no command of frame k acts before
        # k+1's instant: the stand-in makes a setpoint act at max(stamp + latency, receipt).
        render_ahead = (settings.lockstep_render_ahead
                        and px4.params.control_latency_s >= period_ns / 1e9 - 1e-9)
        ahead: tuple | None = None  # (k, frame, truth, pose sample, held streams)
        ahead_logged = False

        for lk, streams in links:
            lk.send(streams.due(0.0, px4.build, px4.texts))
        if settings.lockstep and settings.lockstep_start_wait_s > 0:
            # Hold time at 0 until padland's gateway engages lockstep (its handshake, then its
            # first setpoint: it streams holds from the start), so no frame is ever published
            # in real time and the whole run repeats; without it, real time after
            # lockstep_start_wait_s.
            give_up = time.monotonic() + settings.lockstep_start_wait_s
            while not stop.is_set() and not lock["engaged"] and time.monotonic() < give_up:
                serve(min(POLL_SLICE_S, max(give_up - time.monotonic(), 0.0)))
            if not lock["engaged"]:
                log.info("no lockstep handshake within %.1f s: real time",
                         settings.lockstep_start_wait_s)
        while not stop.is_set():
            t_ns = k * period_ns
            t_s, sim_time.ns = t_ns / 1e9, t_ns
            if ahead is not None and ahead[0] == k:
                _, frame, truth, sample, held = ahead  # rendered while frame k-1 was worked on
                for lk, out in held:
                    lk.send(out)
                # Its wall stamp is when it goes out, so the hops measured from it stay the
                # pipeline's own (frame -> observation would count the hold otherwise).
                wall = {"source_wall_ns": time.time_ns()}
                truth = truth.model_copy(update={"header": truth.header.model_copy(update=wall)})
                if frame is not None:
                    frame = frame.model_copy(update={
                        "header": frame.header.model_copy(update=wall)})
            else:
                advance(t_s)
                sample = None
                if lock["engaged"]:
                    # The pose at the frame's instant, whatever the stream's phase: the
                    # controller waits for it (its telemetry_wait_s), so the telemetry it flies
                    # a frame with is the same in every run. The first lockstep frame's goes even
                    # if the stream sent one then: that one may predate the gateway's handshake.
                    sample = px4.streams.sample(LOCAL_POSITION_NED_ID, t_s, px4.build,
                                                again=lock["first_frame"])
                    lock["first_frame"] = False
                frame, truth = shoot(t_ns)
            ahead = None
            if sample:
                link.send(sample)
            clocks.put(Clock(header=bus.header(t_ns)))
            if frame is not None:
                frames.put(frame)
            else:
                bus.counters.count("frames_dropped")
            truths.put(truth)
            detail["frames"] = k + 1
            if lock["engaged"] and frame is None:
                serve(0.0)  # a dropped frame has no answer to wait for
            elif lock["engaged"]:
                detail["lockstep_engaged"] = 1
                expected_ms = (frame.header.stamp_ns // 1_000_000) % 2**32
                if render_ahead:
                    if not ahead_logged:
                        ahead_logged = True
                        log.info("lockstep: each frame is rendered while the pipeline works on "
                                 "the one before (control latency %.3f s >= frame period %.3f s)",
                                 px4.params.control_latency_s, period_ns / 1e9)
                    held: list = []
                    advance((k + 1) * period_ns / 1e9, held)
                    sample = px4.streams.sample(LOCAL_POSITION_NED_ID, (k + 1) * period_ns / 1e9,
                                                px4.build)
                    ahead = (k + 1, *shoot((k + 1) * period_ns), sample, held)
                detail["lockstep_waiting_ms"] = expected_ms
                give_up = time.monotonic() + settings.lockstep_timeout_s
                while not stop.is_set() and lock["engaged"]:
                    answered = serve(min(POLL_SLICE_S, max(give_up - time.monotonic(), 0.0)))
                    if expected_ms in answered:
                        break
                    if time.monotonic() >= give_up:
                        bus.counters.count("lockstep_timeouts")
                        log.warning("lockstep: no setpoint for the frame at %.2f s within %.1f s;"
                                    " going on", t_s, settings.lockstep_timeout_s)
                        break
                detail["lockstep_waiting_ms"] = -1
                wall_deadline = time.monotonic()
            else:
                # Real time: streams keep their sim-time rates between frames.
                frame_wall_s = time.monotonic()
                wall_deadline = max(wall_deadline + period_ns / 1e9, frame_wall_s - 0.5)
                next_s = (k + 1) * period_ns / 1e9
                serve(0.0)  # at least once a frame, even when behind schedule (a loaded machine)
                while (not stop.is_set() and not lock["engaged"]
                       and (left := wall_deadline - time.monotonic()) > 0):
                    serve(min(left, STREAM_STEP_S))
                    if lock["engaged"]:
                        break  # the gateway's first setpoint: from the next frame on, lockstep
                    advance(min(next_s - STREAM_STEP_S / 2,
                                t_s + (time.monotonic() - frame_wall_s)))
            detail.update(mavlink_in=link.received, mavlink_out=link.sent,
                          mavlink_bad=link.bad_data, flight_mode=px4.flight_mode.value,
                          **px4.counters)
            k += 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
