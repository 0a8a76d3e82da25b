"""Properties over random input sequences: never a descent unless tracking, never a raise.

The inputs are anything the schemas accept (TrackState.x and Telemetry.height_agl_m are any
finite float, angles within +-4 pi, the rangefinder within [0, 1000] m), in any order, with any
staleness, in and out of offboard. Each command must also become a schema-valid Setpoint.
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import Header, SetpointMode, TrackStatus
from services.controller.__main__ import to_setpoint
from services.controller.landing import (
    FinalAction,
    LandingConfig,
    LandingController,
    LandingInputs,
    TrackInput,
    VehicleInput,
)
from services.controller.presets import PRESETS
from services.controller.tilt import Intrinsics

T0_NS = 10**12
FRAME_NS = 50_000_000

any_float = st.floats(allow_nan=False, allow_infinity=False)
near = st.floats(-400.0, 400.0)  # offsets that keep the pad in or near the view
angle = st.floats(-4 * math.pi, 4 * math.pi)
intrinsics = st.one_of(st.none(), st.builds(
    Intrinsics, st.floats(1e-3, 1e4), st.floats(1e-3, 1e4), st.floats(-1e4, 1e4),
    st.floats(-1e4, 1e4)), st.just(Intrinsics(205.5, 205.5, 320.0, 240.0)))
frame = st.fixed_dictionaries({
    "status": st.sampled_from([TrackStatus.TRACKING, TrackStatus.TRACKING, TrackStatus.COASTING,
                               TrackStatus.LOST, None]),
    "age_ns": st.sampled_from([0, 0, 30_000_000, 2_000_000_000]),  # fresh, fresh, late, stale
    "dx": st.one_of(near, any_float),
    "dy": st.one_of(near, any_float),
    "size": st.one_of(st.floats(1.0, 500.0), any_float),
    "square": st.one_of(st.floats(-10.0, 10.0), any_float),
    "theta": st.one_of(st.floats(-0.8, 0.8), any_float),
    "k": intrinsics,
    "height": st.one_of(st.floats(-1.0, 20.0), any_float, st.just(1e6)),
    "rangefinder": st.one_of(st.none(), st.floats(0.0, 1000.0)),
    "roll": st.one_of(st.floats(-0.3, 0.3), angle),
    "pitch": st.one_of(st.floats(-0.3, 0.3), angle),
    "yaw": angle,
    "north": st.one_of(st.floats(-50.0, 50.0), any_float),
    "east": st.one_of(st.floats(-50.0, 50.0), any_float),
    "offboard": st.sampled_from([True, True, True, False]),
    "telemetry_age_ns": st.sampled_from([0, 0, 0, 1_000_000_000]),
    "dt_frames": st.sampled_from([1, 1, 1, 0, 10, 40]),
})
configs = st.builds(
    lambda preset, action, retries, timeout_s, fappr_m: LandingConfig(
        preset=PRESETS[preset], final_action=action, max_retries=retries,
        target_timeout_s=timeout_s, search_timeout_s=3.0, final_approach_height_m=fappr_m),
    st.sampled_from(sorted(PRESETS)), st.sampled_from(list(FinalAction)), st.integers(0, 3),
    st.sampled_from([0.0, 0.2, 1.5]), st.sampled_from([0.0, 0.0, 0.3]))


@settings(max_examples=150, deadline=None)
@given(configs, st.lists(frame, min_size=1, max_size=60))
def test_no_descent_unless_tracking_and_never_a_raise(cfg: LandingConfig,
                                                      frames: list[dict]) -> None:
    ctrl = LandingController(cfg)
    now = T0_NS
    header = Header(vehicle="uav1", stamp_ns=T0_NS)
    for f in frames:
        now += f["dt_frames"] * FRAME_NS
        track = None
        if f["status"] is not None:
            track = TrackInput(now - f["age_ns"], f["status"], 320.0 + f["dx"], 240.0 + f["dy"],
                               f["size"], f["size"] + f["square"], f["theta"], 640, 480, f["k"])
        vehicle = VehicleInput(now - f["telemetry_age_ns"], f["height"], f["offboard"],
                               f["roll"], f["pitch"], f["yaw"], f["north"], f["east"],
                               f["rangefinder"])
        cmd = ctrl.update(f["dt_frames"] * FRAME_NS / 1e9, LandingInputs(now, track, vehicle))
        tracking = (track is not None and track.status is TrackStatus.TRACKING
                    and f["age_ns"] <= cfg.state_timeout_s * 1e9)
        if cmd.vz_body_mps > 0.0 or cmd.mode is SetpointMode.DESCEND:
            assert tracking, (f, cmd)
        assert cmd.vz_body_mps <= cfg.max_descent_mps
        to_setpoint(header, cmd)  # raises if the command is not a valid Setpoint
