"""The landing controller: phases and their transitions, eq. 15, sign mapping, height sources,
and a kinematic closed loop that loses the pad and lands anyway."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from schemas import HeightSource, LandingPhase, SetpointMode, TrackStatus
from services.controller.landing import (
    FinalAction,
    LandingConfig,
    LandingController,
    LandingInputs,
    Touchdown,
    TrackInput,
    VehicleInput,
    mounting,
)
from services.controller.presets import PRESETS
from services.controller.settings import ControllerSettings
from services.controller.tilt import Intrinsics

W_PX, H_PX = 640, 480
FX_PX = (W_PX / 2) / math.tan(1.0)  # 2.0 rad HFOV: 205.5 px
K = Intrinsics(FX_PX, FX_PX, W_PX / 2, H_PX / 2)
FRAME_S = 0.05  # 20 Hz
FRAME_NS = int(FRAME_S * 1e9)
LAG_S = 0.35  # first-order velocity response of the vehicle
T0_NS = 10**12

P = LandingPhase


def config(**kw: object) -> LandingConfig:
    kw.setdefault("preset", PRESETS["pd"])
    return LandingConfig(**kw)  # type: ignore[arg-type]


def track(dx_px: float = 0.0, dy_px: float = 0.0, theta: float = 0.0, size_px: float = 100.0,
          squareness_px: float = 0.0, status: TrackStatus = TrackStatus.TRACKING,
          stamp_ns: int = T0_NS, intrinsics: Intrinsics | None = None) -> TrackInput:
    """A pad dx right / dy down of the image centre."""
    return TrackInput(stamp_ns, status, W_PX / 2 + dx_px, H_PX / 2 + dy_px, size_px,
                      size_px + squareness_px, theta, W_PX, H_PX, intrinsics)


def inputs(t: TrackInput | None, height_m: float = 3.0, offboard: bool = True,
           now_ns: int = T0_NS, telemetry_age_s: float = 0.0, **veh: float) -> LandingInputs:
    v = VehicleInput(now_ns - int(telemetry_age_s * 1e9), height_m, offboard, **veh)
    return LandingInputs(now_ns, t, v)


class Clock:
    """Steps a scripted sequence one frame at a time."""

    def __init__(self, ctrl: LandingController) -> None:
        self.ctrl, self.k = ctrl, 0

    def step(self, status: TrackStatus | None = TrackStatus.TRACKING, height_m: float = 3.0,
             **kw: float):
        self.k += 1
        now = T0_NS + self.k * FRAME_NS
        t = None if status is None else track(status=status, stamp_ns=now, **kw)
        return self.ctrl.update(FRAME_S, inputs(t, height_m=height_m, now_ns=now))

    def frames(self, seconds: float) -> int:
        return int(round(seconds / FRAME_S))


def test_mode_table_of_the_first_step() -> None:
    cases = [
        (inputs(track(), offboard=False), SetpointMode.HOLD, P.IDLE, "vehicle not in offboard"),
        (inputs(track(), telemetry_age_s=1.0), SetpointMode.HOLD, P.IDLE, "no fresh telemetry"),
        (LandingInputs(T0_NS, track(), None), SetpointMode.HOLD, P.IDLE, "no fresh telemetry"),
        (inputs(None), SetpointMode.HOLD, P.SEARCH, "searching"),
        (inputs(track(status=TrackStatus.LOST)), SetpointMode.HOLD, P.SEARCH, "searching"),
        (inputs(track(stamp_ns=T0_NS - 10**9)), SetpointMode.HOLD, P.SEARCH, "searching"),
        (inputs(track(status=TrackStatus.COASTING)), SetpointMode.HOLD, P.SEARCH, "searching"),
        (inputs(track(dx_px=100)), SetpointMode.TRACK, P.APPROACH, "centring"),
        (inputs(track(dx_px=10, theta=0.3)), SetpointMode.TRACK, P.APPROACH, "centring"),
        (inputs(track(dx_px=10, squareness_px=10)), SetpointMode.TRACK, P.DESCEND, "not square"),
        (inputs(track(dx_px=10)), SetpointMode.DESCEND, P.DESCEND, "square and centred"),
    ]
    for inp, mode, phase, reason in cases:
        c = LandingController(config())
        cmd = c.update(FRAME_S, inp)
        assert (cmd.mode, cmd.phase) == (mode, phase), (reason, cmd)
        assert reason in cmd.reason
        if mode is SetpointMode.HOLD:
            assert (cmd.vx_body_mps, cmd.vy_body_mps, cmd.vz_body_mps, cmd.yaw_rate_radps) == (
                0, 0, 0, 0)
        if mode is SetpointMode.TRACK:
            assert cmd.vz_body_mps == 0.0  # never descends: not square, off-centre, unaligned
        if mode is SetpointMode.DESCEND:
            assert cmd.vz_body_mps > 0.0


def test_not_offboard_keeps_pids_reset() -> None:
    c = LandingController(config(preset=PRESETS["pid"]))
    for k in range(5):
        c.update(FRAME_S, inputs(track(dx_px=40, stamp_ns=T0_NS + k), now_ns=T0_NS + k))
    assert c.pid_x.integral != 0.0
    cmd = c.update(FRAME_S, inputs(track(dx_px=100), offboard=False))
    assert cmd.mode is SetpointMode.HOLD and c.phase is P.IDLE
    for _ in range(20):  # "takeoff": errors keep coming, nothing winds up
        c.update(FRAME_S, inputs(track(dx_px=100), offboard=False))
    assert c.pid_x.integral == 0.0 and not c.pid_x.primed


def test_eq15_with_measured_height_and_bounded_descent() -> None:
    c = LandingController(config(max_descent_mps=0.5))  # pd: Z_f 0.3 m, k_z 1/s
    cmd = c.update(FRAME_S, inputs(track(), height_m=2.7))
    assert cmd.mode is SetpointMode.DESCEND and cmd.phase is P.DESCEND
    assert cmd.height_target_m == pytest.approx(2.4)  # u_z = Z_p - Z_f
    assert cmd.vz_body_mps == pytest.approx(0.3)  # k_z * (Z_p - u_z)
    assert cmd.height_source is HeightSource.LOCAL_FRAME and cmd.height_m == 2.7
    cmd = c.update(FRAME_S, inputs(track(squareness_px=6), height_m=2.7))
    assert cmd.height_target_m == pytest.approx(2.7) and cmd.vz_body_mps == 0.0  # u_z = Z_p
    fast = LandingController(config(preset=PRESETS["original"], max_descent_mps=0.4))
    # original: 0.025 m per frame = 0.5 m/s at 20 Hz, bounded to 0.4
    assert fast.update(FRAME_S, inputs(track(), height_m=3.0)).vz_body_mps == 0.4
    # centring gate (ours): square but 80 px off -> no descent; beyond 90 px for 0.5 s: APPROACH
    clock = Clock(c)
    assert clock.step(dx_px=80, height_m=2.7).vz_body_mps == 0.0
    for _ in range(clock.frames(0.45)):
        assert clock.step(dx_px=95, height_m=2.7).phase is P.DESCEND
    assert clock.step(dx_px=10, height_m=2.7).phase is P.DESCEND  # back: the timer restarts
    for _ in range(clock.frames(0.45)):
        assert clock.step(dx_px=95, height_m=2.7).vz_body_mps == 0.0
    cmd = clock.step(dx_px=95, height_m=2.7)
    cmd = clock.step(dx_px=95, height_m=2.7)
    assert cmd.phase is P.APPROACH and "for 0.5 s" in cmd.phase_reason


def test_a_track_that_never_looks_square_descends_after_the_square_timeout() -> None:
    """Seen with an unseen pad (a screenshot) in ``default``: the track was centred but 4-6 px
    off square for 225 s, and eq. 15 held the height until the sim-time limit."""
    c = LandingController(config(square_timeout_s=2.0))
    clock = Clock(c)
    first = clock.step(squareness_px=6, height_m=2.7)
    assert first.phase is P.DESCEND and first.vz_body_mps == 0.0
    waited = 1
    while (cmd := clock.step(squareness_px=6, height_m=2.7)).vz_body_mps == 0.0:
        waited += 1
        assert cmd.reason == "not square" and waited < 100
    assert waited == clock.frames(2.0)  # 40 frames at 20 Hz: the timeout, to the frame
    assert cmd.mode is SetpointMode.DESCEND and cmd.height_target_m == pytest.approx(2.4)
    assert "not square for 2.0 s (|O_w - O_h| 6.0 px): squareness waived" in cmd.reason
    # Off-centre (the pad moved): no descent, and the wait starts again once centred.
    assert clock.step(squareness_px=6, dx_px=80, height_m=2.7).vz_body_mps == 0.0
    assert clock.step(squareness_px=6, height_m=2.7).vz_body_mps == 0.0
    # Never while not tracking, however long it was waived.
    for _ in range(clock.frames(2.5)):
        clock.step(squareness_px=6, height_m=2.7)
    assert clock.step(status=TrackStatus.COASTING, squareness_px=6, height_m=2.7
                      ).vz_body_mps == 0.0
    never = Clock(LandingController(config(square_timeout_s=0.0)))  # 0: eq. 15 as the paper
    assert all(never.step(squareness_px=6, height_m=2.7).vz_body_mps == 0.0
               for _ in range(never.frames(30.0)))


def test_final_phase_and_landing_at_the_papers_height() -> None:
    c = LandingController(config(final_height_m=1.0, final_descent_mps=0.2))
    clock = Clock(c)
    assert clock.step(height_m=1.5, dx_px=5).phase is P.DESCEND
    cmd = clock.step(height_m=0.9, dx_px=5)
    assert cmd.phase is P.FINAL and "<= 1.00 m" in cmd.phase_reason
    assert cmd.vz_body_mps == pytest.approx(0.2)  # the final descent rate bounds k_z*Z_f
    assert clock.step(height_m=0.19, dx_px=25).phase is P.FINAL  # not centred (20 px)
    assert clock.step(height_m=0.19, dx_px=25).vz_body_mps == 0.0  # at land height: no descent
    assert clock.step(height_m=0.19, dx_px=5, theta=0.1).phase is P.FINAL  # not aligned
    assert clock.step(height_m=0.25, dx_px=5).phase is P.FINAL  # above 0.2 m
    cmd = clock.step(height_m=0.19, dx_px=5)
    assert cmd.mode is SetpointMode.LAND and cmd.phase is P.LANDED
    # latched: even a lost track or a big error keeps sending land
    assert clock.step(TrackStatus.LOST).mode is SetpointMode.LAND
    assert clock.step(dx_px=200, height_m=2.0).mode is SetpointMode.LAND
    # leaving offboard releases the latch
    c.update(FRAME_S, inputs(track(), offboard=False))
    assert c.phase is P.IDLE


def test_loss_coast_climb_reacquire_land_with_reasons() -> None:
    """Each transition of a loss, scripted frame by frame."""
    c = LandingController(config(target_timeout_s=1.0, max_retries=2, search_height_m=8.0))
    clock = Clock(c)
    clock.step(height_m=2.0)  # SEARCH -> APPROACH -> DESCEND
    assert c.phase is P.DESCEND
    cmd = clock.step(TrackStatus.COASTING, height_m=2.0, dx_px=30)
    assert cmd.phase is P.COAST and "coasting" in cmd.phase_reason
    assert cmd.mode is SetpointMode.TRACK and cmd.vz_body_mps == 0.0 and cmd.vy_body_mps > 0
    for _ in range(clock.frames(0.9)):
        cmd = clock.step(TrackStatus.LOST, height_m=2.0)
        assert cmd.phase is P.COAST and cmd.mode is SetpointMode.HOLD
    for _ in range(clock.frames(0.2)):
        cmd = clock.step(TrackStatus.LOST, height_m=2.0)
    assert cmd.phase is P.SEARCH and cmd.retries == 1 and "retry 1 of 2" in cmd.phase_reason
    assert cmd.vz_body_mps < 0.0  # climbing
    assert clock.step(height_m=2.5).phase is P.DESCEND  # re-acquired, centred: descend
    assert any(p is P.APPROACH and "re-acquired" in r for _, p, r in c.transitions)
    for h in (0.9, 0.5, 0.19):
        cmd = clock.step(height_m=h)
    assert cmd.phase is P.LANDED and cmd.retries == 1
    phases = [p for _, p, _ in c.transitions]
    assert phases == [P.SEARCH, P.APPROACH, P.DESCEND, P.COAST, P.SEARCH, P.APPROACH,
                      P.DESCEND, P.FINAL, P.LANDED]


@pytest.mark.parametrize(("action", "mode"), [(FinalAction.LAND, SetpointMode.LAND),
                                              (FinalAction.HOLD, SetpointMode.HOLD),
                                              (FinalAction.RTL, SetpointMode.RTL)])
def test_final_action_after_n_failed_retries(action: FinalAction, mode: SetpointMode) -> None:
    n = 2
    c = LandingController(config(target_timeout_s=0.5, max_retries=n, final_action=action))
    clock = Clock(c)
    for attempt in range(n + 1):
        clock.step(height_m=2.0)
        assert c.phase in (P.APPROACH, P.DESCEND)
        for _ in range(clock.frames(0.6)):
            cmd = clock.step(TrackStatus.LOST, height_m=2.0)
            assert cmd.vz_body_mps <= 0.0
        if attempt < n:
            assert cmd.phase is P.SEARCH and cmd.retries == attempt + 1
    assert cmd.phase is P.FALLBACK and cmd.mode is mode
    assert f"lost {n + 1} times" in cmd.phase_reason and action.value in cmd.phase_reason
    assert (cmd.vx_body_mps, cmd.vy_body_mps, cmd.vz_body_mps) == (0.0, 0.0, 0.0)
    assert clock.step(height_m=2.0).phase is P.FALLBACK  # latched: a late pad changes nothing


def test_search_climbs_on_start_and_times_out() -> None:
    c = LandingController(config(climb_on_start=True, search_height_m=6.0,
                                 search_timeout_s=2.0, final_action=FinalAction.HOLD))
    clock = Clock(c)
    cmd = clock.step(None, height_m=3.0)
    assert cmd.phase is P.SEARCH and cmd.vz_body_mps == -0.5  # max climb
    assert clock.step(None, height_m=5.9).vz_body_mps == pytest.approx(-0.1)
    assert clock.step(None, height_m=6.0).mode is SetpointMode.HOLD  # there
    for _ in range(clock.frames(2.0)):
        cmd = clock.step(None, height_m=6.0)
    assert cmd.phase is P.FALLBACK and "search timed out" in cmd.phase_reason
    assert cmd.mode is SetpointMode.HOLD


def test_lost_in_final_below_the_final_approach_height_lands() -> None:
    c = LandingController(config(final_approach_height_m=0.3))
    clock = Clock(c)
    clock.step(height_m=0.8)
    assert c.phase is P.FINAL
    assert clock.step(TrackStatus.COASTING, height_m=0.5).phase is P.COAST  # too high
    clock.step(height_m=0.5)
    clock.step(height_m=0.28)
    cmd = clock.step(TrackStatus.COASTING, height_m=0.28)
    assert cmd.phase is P.LANDED and cmd.mode is SetpointMode.LAND
    assert "final approach height" in cmd.phase_reason


def test_an_overfilling_pad_descends_on_centring_and_lands_when_lost() -> None:
    """Below the height where the pad fits the view (a 1 m pad, 480 px high at fy 205.5 px:
    0.43 m), eq. 15's squareness no longer gates FINAL's descent; losing the pad then lands
    when ``land_when_overfilled`` is on (off by default)."""
    c = LandingController(config(land_when_overfilled=True))
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    assert c.phase is P.FINAL
    # in view and not square: eq. 15 holds the height
    cmd = clock.step(height_m=0.8, size_px=250, squareness_px=20)
    assert cmd.phase is P.FINAL and cmd.vz_body_mps == 0.0 and cmd.reason == "not square"
    # past the top and bottom edges (500 px > 480 px) and not square: descends, centred
    cmd = clock.step(height_m=0.4, size_px=500, squareness_px=20)
    assert cmd.vz_body_mps > 0.0 and "overfilling" in cmd.reason
    # ... but not when off-centre by more than the landing tolerance (20 px; 60 px in view)
    cmd = clock.step(height_m=0.4, size_px=500, squareness_px=20, dx_px=30)
    assert cmd.vz_body_mps == 0.0 and cmd.reason == "off-centre"
    cmd = clock.step(height_m=0.8, size_px=250, dx_px=30)
    assert cmd.vz_body_mps > 0.0
    clock.step(height_m=0.35, size_px=520)
    cmd = clock.step(TrackStatus.COASTING, height_m=0.3)
    assert cmd.phase is P.LANDED and cmd.mode is SetpointMode.LAND
    assert "overfilled the view" in cmd.phase_reason


def test_final_lands_while_tracking_when_half_the_pad_has_left_the_view() -> None:
    """Hand calculation: a centred, aligned 560 px pad in a 640 x 480 image shows 560 x 480 of
    560 x 560 px: 86 %; 1000 px: 640 x 480 / 1000^2 = 31 %."""
    c = LandingController(config())
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    assert c.visible_fraction(track(size_px=560)) == pytest.approx(480 / 560)
    assert c.visible_fraction(track(size_px=1000)) == pytest.approx(640 * 480 / 1e6)
    assert c.visible_fraction(track(size_px=100, dx_px=370)) == 0.0  # wholly off the image
    cmd = clock.step(height_m=0.5, size_px=560)
    assert cmd.phase is P.FINAL and cmd.mode is SetpointMode.DESCEND
    # too little in view and off-centre past land_overfill_error_px (40 px)
    cmd = clock.step(height_m=0.5, size_px=1000, dx_px=45)
    assert cmd.phase is P.FINAL
    # 30 px: outside the 20 px of Algorithm 2 (below its 0.2 m, 86 % in view), inside the 40 px
    # of an overfilled pad
    cmd = clock.step(height_m=0.18, size_px=560, dx_px=30)
    assert cmd.phase is P.FINAL
    cmd = clock.step(height_m=0.5, size_px=1000, dx_px=30)
    assert cmd.phase is P.LANDED and cmd.mode is SetpointMode.LAND
    assert "31% of the pad in view" in cmd.phase_reason


def test_a_pad_lost_while_it_fits_the_view_coasts_in_final() -> None:
    c = LandingController(config())
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    assert clock.step(TrackStatus.COASTING, height_m=0.8).phase is P.COAST
    # and by default (land_when_overfilled off) an overfilled pad's loss coasts too: no descent
    # without a track
    c = LandingController(config())
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    clock.step(height_m=0.4, size_px=500)
    assert clock.step(TrackStatus.COASTING, height_m=0.4).phase is P.COAST


@pytest.mark.parametrize(("forward_m", "right_m", "height_m"), [(0.05, 0.0, 0.4),
                                                                (0.0, -0.1, 2.0),
                                                                (0.08, 0.03, 0.25)])
def test_the_vehicle_centre_not_the_camera_is_brought_over_the_pad(
        forward_m: float, right_m: float, height_m: float) -> None:
    """Hand calculation, default mounting (image x = right, image y = back): with the vehicle
    centre over the pad, a camera ``forward_m`` ahead and ``right_m`` right of it sees the pad
    ``fx * forward_m / h`` px below the principal point and ``fx * right_m / h`` px left of it;
    the errors must be zero there."""
    c = LandingController(config(camera_position_frd_m=(forward_m, right_m, 0.0)))
    dx, dy = -FX_PX * right_m / height_m, FX_PX * forward_m / height_m
    size = FX_PX * 1.0 / height_m  # the 1 m pad at that height (the height read from its size)
    cmd = c.update(FRAME_S, inputs(track(dx_px=dx, dy_px=dy, size_px=size, intrinsics=K),
                                   height_m=height_m))
    assert cmd.height_m == pytest.approx(height_m)
    assert cmd.e_x_px == pytest.approx(0.0, abs=1e-9)
    assert cmd.e_y_px == pytest.approx(0.0, abs=1e-9)
    # without the offset the same view reads as off-centre by the full shift
    c = LandingController(config())
    cmd = c.update(FRAME_S, inputs(track(dx_px=dx, dy_px=dy, size_px=size, intrinsics=K),
                                   height_m=height_m))
    assert (cmd.e_x_px, cmd.e_y_px) == pytest.approx((-dx, -dy))


def test_climb_target_fits_the_last_known_pad_in_view() -> None:
    """Hand calculation: pad 2 m ahead at 2 m; to see it with its corners (0.707 m) 20 px
    inside the top edge, h = fx * (2 + 0.707) / (240 - 20)."""
    c = LandingController(config(target_timeout_s=0.2, search_height_m=20.0, pad_size_m=1.0))
    clock = Clock(c)
    dy = -FX_PX * 2.0 / 2.0  # pad 2 m ahead: above the centre in the image
    clock.step(height_m=2.0, dy_px=dy, size_px=FX_PX / 2, intrinsics=K)  # 1 m pad at 2 m
    for _ in range(clock.frames(0.3)):
        cmd = clock.step(TrackStatus.LOST, height_m=2.0, intrinsics=K)
    assert cmd.phase is P.SEARCH
    expected = FX_PX * (2.0 + math.sqrt(0.5)) / (H_PX / 2 - 20.0)
    assert cmd.height_target_m == pytest.approx(expected, rel=1e-6)
    assert cmd.vx_body_mps > 0.0 and abs(cmd.vy_body_mps) < 1e-9  # towards the pad, ahead


def test_height_sources() -> None:
    c = LandingController(config(pad_size_m=1.0))
    # rangefinder along the tilted body axis: h = r cos(roll) cos(pitch)
    cmd = c.update(FRAME_S, inputs(track(intrinsics=K), height_m=5.0, rangefinder_m=2.0,
                                   roll_rad=0.1, pitch_rad=-0.2))
    assert cmd.height_source is HeightSource.RANGEFINDER
    assert cmd.height_m == pytest.approx(2.0 * math.cos(0.1) * math.cos(-0.2))
    # pad size: 1 m pad of 102.75 px with fx 205.5 px is 2 m away
    cmd = c.update(FRAME_S, inputs(track(size_px=FX_PX / 2, intrinsics=K), height_m=5.0))
    assert cmd.height_source is HeightSource.PAD_SIZE and cmd.height_m == pytest.approx(2.0)
    # without intrinsics (or while not tracking): the local frame
    cmd = c.update(FRAME_S, inputs(track(size_px=FX_PX / 2), height_m=5.0))
    assert cmd.height_source is HeightSource.LOCAL_FRAME and cmd.height_m == 5.0


def test_sign_mapping_default_mounting() -> None:
    c = LandingController(config(preset=PRESETS["p"]))
    right = c.update(FRAME_S, inputs(track(dx_px=100)))
    assert right.vy_body_mps > 0 and right.vx_body_mps == pytest.approx(0.0)
    c.on_activate()
    above = c.update(FRAME_S, inputs(track(dy_px=-100)))
    assert above.vx_body_mps > 0 and above.vy_body_mps == pytest.approx(0.0)
    c.on_activate()
    assert c.update(FRAME_S, inputs(track(theta=0.3))).yaw_rate_radps > 0


def test_other_mounting_maps_through_axes() -> None:
    assert mounting("right", "back") == ((0.0, 1.0), (-1.0, 0.0), 1.0)
    # image x = forward, image y = right (camera turned 90 deg): pad right in image = ahead
    c = LandingController(config(image_x_axis="forward", image_y_axis="right"))
    cmd = c.update(FRAME_S, inputs(track(dx_px=100)))
    assert cmd.vx_body_mps > 0 and cmd.vy_body_mps == pytest.approx(0.0)
    with pytest.raises(ValueError):
        mounting("right", "left")
    with pytest.raises(ValueError):
        ControllerSettings(image_x_axis="forward", image_y_axis="back")


def test_height_scaling_keeps_metric_gain() -> None:
    c = LandingController(config(preset=PRESETS["p"], reference_height_m=4.0))
    # same metric offset (0.5 m right) at 4 m and 1 m: same velocity command
    v4 = c.update(FRAME_S, inputs(track(dx_px=FX_PX * 0.5 / 4, squareness_px=10), height_m=4))
    c.on_activate()
    v1 = c.update(FRAME_S, inputs(track(dx_px=FX_PX * 0.5 / 1, squareness_px=10), height_m=1))
    assert v1.vy_body_mps == pytest.approx(v4.vy_body_mps)


def test_settings_overrides_reach_the_core() -> None:
    s = ControllerSettings(preset="pid", xy_kp=0.02, yaw_kd=0.0, land_height_m=0.4,
                           final_action="rtl", max_retries=5)
    cfg = s.landing_config()
    assert cfg.preset.x.kp == 0.02 and cfg.preset.y.kp == 0.02
    assert cfg.preset.x.ki == PRESETS["pid"].x.ki
    assert cfg.preset.yaw.kd == 0.0 and cfg.preset.yaw.kp == PRESETS["pid"].yaw.kp
    assert cfg.preset.descent.land_height_m == 0.4 and cfg.final_action is FinalAction.RTL
    assert cfg.max_retries == 5
    original = ControllerSettings(preset="original").landing_config().preset
    assert original.max_xy_speed_mps == 0.75 and original.descent.per_frame


# -- kinematic closed loop ---------------------------------------------------------------------
def fold(a: float) -> float:
    return (a + math.pi / 4) % (math.pi / 2) - math.pi / 4


def fly(cfg: LandingConfig, height_m: float, offset_px: tuple[float, float],
        duration_s: float, square: bool, pad_yaw_rad: float = 0.3, noise_px: float = 0.5,
        seed: int = 7, hidden_s: tuple[float, float] | None = None, coast_s: float = 1.0,
        bias_ne_mps: Callable[[float], tuple[float, float]] = lambda t_s: (0.0, 0.0),
        ) -> tuple[list[tuple], LandingController]:
    """Pad at the NED origin, vehicle placed so the pad shows ``offset_px`` from the centre.

    Camera: pinhole, default mounting, straight down. Vehicle: NED velocity follows the body
    command (rotated by yaw) with a first-order lag; yaw rate and vz likewise; the command from
    frame k acts from frame k+1 (one frame of delay). While ``hidden_s`` the tracker's stand-in
    reports its last estimate as ``coasting`` for ``coast_s``, then ``lost``. ``bias_ne_mps(t)``:
    the autopilot's velocity estimate is the truth plus this, and it flies the estimate to the
    command (so truly the command minus the bias); telemetry reports the estimate.
    Returns rows (t, e_x, e_y, theta, h, mode, phase, vz, status) and the controller.
    """
    rng = np.random.default_rng(seed)
    ctrl = LandingController(cfg)
    h, psi = height_m, 0.0
    pos = np.array([offset_px[1] * h / FX_PX, -offset_px[0] * h / FX_PX])  # [north, east]
    vel, vz, yaw_rate = np.zeros(2), 0.0, 0.0
    active = None
    out = []
    substeps = 10
    last = None
    for k in range(int(duration_s / FRAME_S)):
        t_s = k * FRAME_S
        t_ns = T0_NS + k * FRAME_NS
        d = -pos
        fwd = math.cos(psi) * d[0] + math.sin(psi) * d[1]
        rgt = -math.sin(psi) * d[0] + math.cos(psi) * d[1]
        size = FX_PX * 1.0 / h
        x = W_PX / 2 + FX_PX * rgt / h + rng.normal(0.0, noise_px)
        y = H_PX / 2 - FX_PX * fwd / h + rng.normal(0.0, noise_px)
        tr = TrackInput(t_ns, TrackStatus.TRACKING, x, y, size, size if square else size + 20,
                        fold(pad_yaw_rad - psi), W_PX, H_PX, K)
        if hidden_s is not None and hidden_s[0] <= t_s < hidden_s[1] and last is not None:
            status = (TrackStatus.COASTING if t_s < hidden_s[0] + coast_s else TrackStatus.LOST)
            tr = TrackInput(t_ns, status, *[getattr(last, f) for f in (
                "x_c_px", "y_c_px", "width_px", "height_px", "theta_rad")], W_PX, H_PX, K)
        else:
            last = tr
        bias = np.asarray(bias_ne_mps(t_s))
        veh = VehicleInput(t_ns, h, True, yaw_rad=psi, north_m=pos[0], east_m=pos[1],
                           north_mps=vel[0] + bias[0], east_mps=vel[1] + bias[1])
        cmd = ctrl.update(FRAME_S if k else 0.0, LandingInputs(t_ns, tr, veh))
        out.append((t_s, W_PX / 2 - tr.x_c_px, H_PX / 2 - tr.y_c_px, tr.theta_rad, h, cmd.mode,
                    cmd.phase, cmd.vz_body_mps, tr.status))
        if cmd.mode is SetpointMode.LAND:
            break
        for _ in range(substeps):
            dt = FRAME_S / substeps
            if active is not None:
                c, s = math.cos(psi), math.sin(psi)
                v_cmd = np.array([c * active.vx_body_mps - s * active.vy_body_mps,
                                  s * active.vx_body_mps + c * active.vy_body_mps])
                vel += (v_cmd - bias - vel) * dt / LAG_S
                vz += (active.vz_body_mps - vz) * dt / LAG_S
                yaw_rate += (active.yaw_rate_radps - yaw_rate) * dt / LAG_S
            pos += vel * dt
            h -= vz * dt
            psi += yaw_rate * dt
        active = cmd
    return out, ctrl


@pytest.mark.parametrize("preset", ["p", "pd", "pid"])
@pytest.mark.parametrize("height_m", [4.0, 1.5])
def test_closed_loop_centres_without_oscillation(preset: str, height_m: float) -> None:
    # Not square, never waived: the height is held while it centres.
    log, _ = fly(config(preset=PRESETS[preset], square_timeout_s=0.0), height_m, (150.0, -60.0),
                 20.0, square=False)
    e = np.array([(r[1], r[2]) for r in log])
    err = np.hypot(e[:, 0], e[:, 1])
    settled = np.flatnonzero(err > 5.0)
    t_settle = log[settled[-1] + 1][0] if settled.size else 0.0
    # pid's integral, tuned on the realistic sim against wind and a moving pad, overshoots a
    # step and creeps in the last pixels on this disturbance-free plant (measured: settled in
    # 9.5 s at 4 m and 8.2 s at 1.5 m, overshoot 12.9 and 10.4 px)
    limit_s, overshoot_px = (10.0, 15.0) if preset == "pid" else (8.0, 8.0)
    assert t_settle < limit_s, f"{preset} at {height_m} m: still > 5 px at {t_settle:.1f} s"
    # initial e_x < 0 (pad right of centre): overshoot means e_x > 0 afterwards
    assert e[:, 0].max() < overshoot_px, f"overshoot {e[:, 0].max():.1f} px"
    assert err[-100:].max() < 5.0  # no sustained oscillation over the last 5 s
    assert abs(log[-1][3]) < 0.02  # aligned with the pad


def test_closed_loop_unscaled_gains_oscillate_low() -> None:
    """Why height scaling is on by default: 4 m gains at 0.8 m overshoot several times."""
    from dataclasses import replace
    low = {"final_height_m": 0.0, "square_timeout_s": 0.0}  # the height held at 0.8 m
    scaled = fly(config(preset=PRESETS["p"], **low), 0.8, (100.0, 0.0), 10.0, square=False)[0]
    raw_preset = replace(PRESETS["p"], height_scaled_gains=False)
    raw = fly(config(preset=raw_preset, **low), 0.8, (100.0, 0.0), 10.0, square=False)[0]
    assert max(r[1] for r in scaled) < 5.0
    assert max(r[1] for r in raw) > 15.0


@pytest.mark.parametrize("preset", ["original", "p", "pd", "pid"])
def test_closed_loop_lands_on_the_pad(preset: str) -> None:
    log, _ = fly(config(preset=PRESETS[preset]), 4.0, (150.0, -60.0), 90.0, square=True,
                 noise_px=0.0 if preset == "original" else 0.5)  # its 0.5 px square test
    t, e_x, e_y, theta, h, mode, phase, _, _ = log[-1]
    assert mode is SetpointMode.LAND and phase is P.LANDED, f"not landed: {t:.0f} s, {h:.2f} m"
    # Algorithm 2's height, or where land_visible_fraction (0.75) of the 1 m pad is in view (the
    # view is W/fx h by H/fx h: 7.27 h^2 = 0.75 at 0.321 m), whichever comes first (the velocity
    # lag may carry it lower).
    fraction = LandingConfig(preset=PRESETS[preset]).land_visible_fraction
    land_m = max(PRESETS[preset].descent.land_height_m,
                 math.sqrt(fraction * FX_PX**2 / (W_PX * H_PX)))
    assert 0.05 < h <= land_m
    assert abs(e_x) < 20.0 and abs(e_y) < 20.0  # Algorithm 2's condition
    assert abs(theta) < 0.05  # heading aligned at hand-over
    heights = [r[4] for r in log]
    assert all(b <= a + 1e-9 for a, b in zip(heights, heights[1:], strict=False))  # never climbs


def test_closed_loop_recovers_from_a_hidden_pad() -> None:
    """Pad hidden for 3 s mid-descent: coast (no descent), climb, re-acquire, land."""
    log, ctrl = fly(config(target_timeout_s=1.5), 4.0, (80.0, -40.0), 90.0, square=True,
                    hidden_s=(6.0, 9.0))
    assert log[-1][5] is SetpointMode.LAND
    phases = [p for _, p, _ in ctrl.transitions]
    assert phases[:4] == [P.SEARCH, P.APPROACH, P.DESCEND, P.COAST]
    assert P.SEARCH in phases[4:] and phases[-1] is P.LANDED and ctrl.retries == 1
    hidden = [r for r in log if 6.0 <= r[0] < 9.0]
    assert all(r[7] <= 0.0 for r in hidden)  # never descends while hidden
    assert min(r[7] for r in hidden) < 0.0  # climbed
    assert all(r[7] <= 0.0 for r in log if r[8] is not TrackStatus.TRACKING)


def test_touchdown_in_offboard_descends_after_the_landing_condition_until_disarmed() -> None:
    """``touchdown`` offboard: LANDED keeps OFFBOARD and descends at touchdown_descent_mps,
    centring while the pad is tracked, with zero horizontal velocity once it is lost."""
    c = LandingController(config(touchdown=Touchdown.OFFBOARD, touchdown_descent_mps=0.4))
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    cmd = clock.step(height_m=0.18, size_px=600, dx_px=10)
    assert cmd.phase is P.LANDED and cmd.mode is SetpointMode.DESCEND
    assert cmd.vz_body_mps == pytest.approx(0.4)
    assert cmd.vy_body_mps > 0.0  # the pad right of the image centre: fly right
    for status in (TrackStatus.COASTING, TrackStatus.LOST, None):
        cmd = clock.step(status, height_m=0.1)
        assert cmd.phase is P.LANDED and cmd.mode is SetpointMode.DESCEND
        assert cmd.vz_body_mps == pytest.approx(0.4)
        assert cmd.vx_body_mps == cmd.vy_body_mps == cmd.yaw_rate_radps == 0.0
    # the default hands over to the autopilot's land
    c = LandingController(config())
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    assert clock.step(height_m=0.18, size_px=600).mode is SetpointMode.LAND


def test_the_velocity_observer_holds_the_pad_against_an_autopilot_velocity_error() -> None:
    """The autopilot flies its estimated velocity, off the truth by 0.2 m/s swinging over 6-8 s
    (PX4 SIH's EKF here was off by 0.12-0.30 m/s, correlated over seconds: docs/px4.md).
    Measured on this plant at 1.5 m (last 15 s of 30): the PID alone leaves 0.22 m mean offset,
    with the observer (tau 0.1 s) 0.02 m."""
    def bias(t_s: float) -> tuple[float, float]:
        return 0.2 * math.sin(2 * math.pi * t_s / 6.0), 0.2 * math.cos(2 * math.pi * t_s / 8.0)

    offsets = {}
    for observer in (False, True):
        cfg = config(preset=PRESETS["pid"], velocity_observer=observer,
                     velocity_observer_tau_s=0.1, square_timeout_s=0.0)  # held at 1.5 m
        log, _ = fly(cfg, 1.5, (80.0, -40.0), 30.0, square=False, bias_ne_mps=bias)
        e = np.array([(r[1], r[2], r[4]) for r in log])[-300:]
        offsets[observer] = float(np.mean(np.hypot(e[:, 0], e[:, 1]) * e[:, 2] / FX_PX))
    assert offsets[False] > 0.15
    assert offsets[True] < 0.03


def test_with_the_observer_the_landing_condition_needs_the_vehicle_still() -> None:
    c = LandingController(config(velocity_observer=True, land_max_speed_mps=0.05))
    clock = Clock(c)
    clock.step(height_m=0.8, size_px=250)
    c.observer.rel_north_mps, c.observer.rel_east_mps = 0.2, 0.0  # moving over the pad
    e = c.errors(track(size_px=600), 0.0, 0.0, 0.18)
    assert not c.landing_condition(0.18, e)
    c.observer.rel_north_mps = 0.03
    assert c.landing_condition(0.18, e)
    c.observer.gap()  # not measured: not known to be still
    assert not c.landing_condition(0.18, e)
