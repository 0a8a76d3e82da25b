"""Sim shell: ``python -m services.sim [--config FILE]``; see the package docstring."""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import zenoh

from schemas import Clock, Frame, GroundTruth, keys
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.runtime import (
    Bus,
    BusSettings,
    start_service,
    zenoh_config,
)
from services.sim.camera_model import Mounting, Renderer, make_intrinsics
from services.sim.dynamics import DynamicsParams
from services.sim.mavlink_link import LinkError, MavlinkLink
from services.sim.px4 import Px4Params
from services.sim.settings import SimSettings
from services.sim.world import World, place

EXIT_CONFIG_ERROR = 2
POLL_SLICE_S = 0.1  # [s] wall; longest MAVLink wait before re-checking stop and deadlines


class SimTime:
    """The sim's own clock (it is the clock source), in the shape of a bus clock."""

    def __init__(self) -> None:
        self.ns = 0

    def now_ns(self) -> int:
        """Sim time [ns]."""
        return self.ns

    def close(self) -> None:
        """Nothing to release."""


def build_world(s: SimSettings, pad_image) -> World:  # noqa: ANN001 (BGR uint8 array)
    """The world the settings describe."""
    pad_ne = None if s.pad_north_m is None else (s.pad_north_m, s.pad_east_m)
    placement = place(s.seed, s.pad_offset_max_m, pad_ne, s.pad_yaw_rad, s.vehicle_yaw_rad)
    renderer = Renderer(pad_image, s.pad_size_m, placement.ground_seed,
                        Mounting(s.image_x_axis, s.image_y_axis),
                        make_intrinsics(s.camera_width_px, s.camera_height_px, s.camera_hfov_rad),
                        s.camera_width_px, s.camera_height_px)
    dyn = DynamicsParams(s.tau_xy_s, s.tau_z_s, s.tau_yaw_s, s.max_speed_xy_mps,
                         s.max_speed_up_mps, s.max_speed_down_mps)
    px4 = Px4Params(s.com_of_loss_t_s, s.com_disarm_land_s, s.com_disarm_prflt_s,
                    s.takeoff_speed_mps, s.land_speed_mps, s.takeoff_alt_m,
                    home_lat_deg=s.home_lat_deg, home_lon_deg=s.home_lon_deg,
                    home_alt_amsl_m=s.home_alt_amsl_m, position_rate_hz=s.position_rate_hz)
    return World(placement, renderer, dyn, px4)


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
    except (FileNotFoundError, ValueError, LinkError) as exc:
        print(f"sim: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    world = build_world(settings, pad)
    with link, zenoh.open(zenoh_config(bus_settings)) as session:
        return run(session, bus_settings, settings, world, link, stop)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: SimSettings, world: World,
        link: MavlinkLink, stop: threading.Event) -> int:
    """The sim loop (never reads env or argv); returns the exit status."""
    sim_time = SimTime()
    # The sim is the clock source: its stamps and status carry its own time.
    with Bus(session, bus_settings, "sim", stop, clock=sim_time) as bus:
        clocks = bus.publisher(keys.SIM_CLOCK, Clock)
        frames = bus.publisher(keys.FRAME, Frame)
        truths = bus.publisher(keys.GROUND_TRUTH, GroundTruth)
        intrinsics, px4 = world.renderer.intrinsics, world.px4
        detail = bus.counters.detail
        detail.update(frames=0, lockstep_timeouts=0, lockstep_engaged=0, lockstep_waiting_ms=-1,
                      mavlink_in=0, mavlink_out=0, mavlink_bad=0,
                      flight_mode=px4.flight_mode.value, **px4.counters)
        bus.announce()
        period_ns = settings.period_ms * 1_000_000
        k, wall_deadline = 0, time.monotonic()

        def serve(t_s: float, wait_s: float) -> list:
            msgs = link.poll(wait_s)
            for msg in msgs:
                link.send(px4.handle(msg, t_s))
            return msgs

        while not stop.is_set():
            t_ns = k * period_ns
            t_s, sim_time.ns = t_ns / 1e9, t_ns
            world.advance_to(t_s)
            link.send(px4.due(t_s))
            clocks.put(Clock(header=bus.header(t_ns)))
            wall_ns = time.time_ns()
            frames.put(Frame.from_image(bus.header(t_ns, wall_ns), world.render(), intrinsics))
            truths.put(world.ground_truth(bus.header(t_ns, wall_ns)))
            detail["frames"] = k + 1
            # Lockstep engages with the first setpoint ever received; until then (no gateway
            # yet) the sim runs in real time so a late client sees 1 Hz heartbeats.
            if settings.lockstep and px4.last_setpoint_time_boot_ms is not None:
                detail["lockstep_engaged"] = 1
                expected_ms = (t_ns // 1_000_000) % 2**32
                detail["lockstep_waiting_ms"] = expected_ms
                give_up = time.monotonic() + settings.lockstep_timeout_s
                while not stop.is_set():
                    msgs = serve(t_s, min(POLL_SLICE_S, max(give_up - time.monotonic(), 0.0)))
                    if any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                           and m.time_boot_ms == expected_ms for m in msgs):
                        break
                    if time.monotonic() >= give_up:
                        bus.counters.count("lockstep_timeouts")
                        break
                detail["lockstep_waiting_ms"] = -1
                wall_deadline = time.monotonic()
            else:
                wall_deadline = max(wall_deadline + period_ns / 1e9, time.monotonic() - 0.5)
                while not stop.is_set() and (left := wall_deadline - time.monotonic()) > 0:
                    serve(t_s, min(left, POLL_SLICE_S))
            detail.update(mavlink_in=link.received, mavlink_out=link.sent,
                          mavlink_bad=link.bad_data, flight_mode=px4.flight_mode.value,
                          **px4.counters)
            k += 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
