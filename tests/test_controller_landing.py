"""The landing controller: mode table, eq. 15, sign mapping, and a kinematic closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas import SetpointMode, TrackStatus
from services.controller.landing import (
    LandingConfig,
    LandingController,
    LandingInputs,
    LandingState,
    TrackInput,
    VehicleInput,
    mounting,
)
from services.controller.pid import PRESETS
from services.controller.settings import ControllerSettings

W_PX, H_PX = 640, 480
FX_PX = (W_PX / 2) / math.tan(1.0)  # 2.0 rad HFOV: 205.5 px
FRAME_S = 0.05  # 20 Hz
LAG_S = 0.35  # first-order velocity response of the vehicle
T0_NS = 10**12


def config(**kw: object) -> LandingConfig:
    kw.setdefault("preset", PRESETS["pd"])
    return LandingConfig(**kw)  # type: ignore[arg-type]


def track(dx_px: float = 0.0, dy_px: float = 0.0, theta: float = 0.0, size_px: float = 100.0,
          squareness_px: float = 0.0, status: TrackStatus = TrackStatus.TRACKING,
          stamp_ns: int = T0_NS) -> TrackInput:
    """A pad dx right / dy down of the image centre."""
    return TrackInput(stamp_ns, status, W_PX / 2 + dx_px, H_PX / 2 + dy_px, size_px,
                      size_px + squareness_px, theta, W_PX, H_PX)


def inputs(t: TrackInput | None, height_m: float = 3.0, offboard: bool = True,
           now_ns: int = T0_NS, telemetry_age_s: float = 0.0) -> LandingInputs:
    veh = VehicleInput(now_ns - int(telemetry_age_s * 1e9), height_m, offboard)
    return LandingInputs(now_ns, t, veh)


def test_mode_table() -> None:
    c = LandingController(config())
    cases = [
        (inputs(track(), offboard=False), SetpointMode.HOLD, "vehicle not in offboard"),
        (inputs(track(), telemetry_age_s=1.0), SetpointMode.HOLD, "no fresh telemetry"),
        (LandingInputs(T0_NS, track(), None), SetpointMode.HOLD, "no fresh telemetry"),
        (inputs(None), SetpointMode.HOLD, "no track state yet"),
        (inputs(track(status=TrackStatus.LOST)), SetpointMode.HOLD, "track lost"),
        (inputs(track(stamp_ns=T0_NS - 10**9)), SetpointMode.HOLD, "stale"),
        (inputs(track(squareness_px=10)), SetpointMode.TRACK, "not square"),
        (inputs(track(dx_px=100)), SetpointMode.TRACK, "centring"),
        (inputs(track(status=TrackStatus.COASTING)), SetpointMode.TRACK, "coasting"),
        (inputs(track(dx_px=10)), SetpointMode.DESCEND, "square and centred"),
    ]
    for inp, mode, reason in cases:
        cmd = c.update(FRAME_S, inp)
        assert cmd.mode is mode, (reason, cmd)
        assert reason in cmd.reason
        if mode is SetpointMode.HOLD:
            assert (cmd.vx_body_mps, cmd.vy_body_mps, cmd.vz_body_mps, cmd.yaw_rate_radps) == (
                0, 0, 0, 0)
        if mode is SetpointMode.TRACK:
            assert cmd.vz_body_mps == 0.0  # never descends: coasting, not square, off-centre
        if mode is SetpointMode.DESCEND:
            assert cmd.vz_body_mps > 0.0


def test_not_offboard_keeps_pids_reset() -> None:
    c = LandingController(config(preset=PRESETS["pid"]))
    for k in range(5):
        c.update(FRAME_S, inputs(track(dx_px=40, stamp_ns=T0_NS + k), now_ns=T0_NS + k))
    assert c.pid_x.integral != 0.0
    cmd = c.update(FRAME_S, inputs(track(dx_px=100), offboard=False))
    assert cmd.mode is SetpointMode.HOLD and c.state is LandingState.INACTIVE
    for _ in range(20):  # "takeoff": errors keep coming, nothing winds up
        c.update(FRAME_S, inputs(track(dx_px=100), offboard=False))
    assert c.pid_x.integral == 0.0 and not c.pid_x.primed


def test_eq15_with_measured_height_and_descent_velocity() -> None:
    c = LandingController(config(descent_step_m=0.3, descent_gain_per_s=1.0,
                                 max_descent_mps=0.5))
    cmd = c.update(FRAME_S, inputs(track(), height_m=2.7))
    assert cmd.mode is SetpointMode.DESCEND
    assert cmd.height_target_m == pytest.approx(2.4)  # u_z = Z_p - Z_f
    assert cmd.vz_body_mps == pytest.approx(0.3)  # k_z * (Z_p - u_z)
    cmd = c.update(FRAME_S, inputs(track(squareness_px=6), height_m=2.7))
    assert cmd.height_target_m == pytest.approx(2.7) and cmd.vz_body_mps == 0.0  # u_z = Z_p
    fast = LandingController(config(descent_step_m=2.0, max_descent_mps=0.5))
    assert fast.update(FRAME_S, inputs(track(), height_m=3.0)).vz_body_mps == 0.5  # clamped
    # centring gate (ours): square but 80 px off -> no descent
    assert c.update(FRAME_S, inputs(track(dx_px=80), height_m=2.7)).vz_body_mps == 0.0


def test_landing_condition_latches() -> None:
    c = LandingController(config(land_height_m=0.6, descent_step_m=0.3, land_max_error_px=20))
    assert c.update(FRAME_S, inputs(track(dx_px=5), height_m=1.0)).mode is SetpointMode.DESCEND
    assert c.update(FRAME_S, inputs(track(dx_px=25), height_m=0.85)).mode is not SetpointMode.LAND
    assert c.update(FRAME_S, inputs(track(dx_px=5, theta=0.1), height_m=0.85)  # not aligned
                    ).mode is not SetpointMode.LAND
    cmd = c.update(FRAME_S, inputs(track(dx_px=5), height_m=0.85))  # u_z = 0.55 <= 0.6
    assert cmd.mode is SetpointMode.LAND and c.state is LandingState.LAND
    # latched: even a lost track or a big error keeps sending land
    for inp in (inputs(track(status=TrackStatus.LOST)), inputs(track(dx_px=200), height_m=2)):
        assert c.update(FRAME_S, inp).mode is SetpointMode.LAND
    # coasting never lands
    c2 = LandingController(config())
    assert c2.update(FRAME_S, inputs(track(status=TrackStatus.COASTING), height_m=0.5)
                     ).mode is SetpointMode.TRACK
    # leaving offboard releases the latch
    c.update(FRAME_S, inputs(track(), offboard=False))
    assert c.update(FRAME_S, inputs(track(), height_m=3.0)).mode is SetpointMode.DESCEND


def test_sign_mapping_default_mounting() -> None:
    c = LandingController(config(height_scaled_gains=False))
    right = c.update(FRAME_S, inputs(track(dx_px=50, squareness_px=10)))
    assert right.vy_body_mps > 0 and right.vx_body_mps == pytest.approx(0.0)
    c.on_activate()
    above = c.update(FRAME_S, inputs(track(dy_px=-50, squareness_px=10)))
    assert above.vx_body_mps > 0 and above.vy_body_mps == pytest.approx(0.0)
    c.on_activate()
    assert c.update(FRAME_S, inputs(track(theta=0.3))).yaw_rate_radps > 0


def test_other_mounting_maps_through_axes() -> None:
    assert mounting("right", "back") == ((0.0, 1.0), (-1.0, 0.0), 1.0)
    # image x = forward, image y = right (camera turned 90 deg): pad right in image = ahead
    c = LandingController(config(image_x_axis="forward", image_y_axis="right"))
    cmd = c.update(FRAME_S, inputs(track(dx_px=50, squareness_px=10)))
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
    s = ControllerSettings(preset="pid", xy_kp=0.02, yaw_kd=0.0)
    cfg = s.landing_config()
    assert cfg.preset.xy.kp == 0.02 and cfg.preset.xy.ki == PRESETS["pid"].xy.ki
    assert cfg.preset.yaw.kd == 0.0 and cfg.preset.yaw.kp == PRESETS["pid"].yaw.kp


# -- kinematic closed loop ---------------------------------------------------------------------
def fold(a: float) -> float:
    return (a + math.pi / 4) % (math.pi / 2) - math.pi / 4


def fly(cfg: LandingConfig, height_m: float, offset_px: tuple[float, float],
        duration_s: float, square: bool, pad_yaw_rad: float = 0.3, noise_px: float = 0.5,
        seed: int = 7) -> list[tuple[float, float, float, float, float, SetpointMode]]:
    """Pad at the NED origin, vehicle placed so the pad shows ``offset_px`` from the centre.

    Camera: pinhole, default mounting, straight down. Vehicle: NED velocity follows the body
    command (rotated by yaw) with a first-order lag; yaw rate and vz likewise; the command from
    frame k acts from frame k+1 (one frame of delay). Returns (t, e_x, e_y, theta, h, mode).
    """
    rng = np.random.default_rng(seed)
    ctrl = LandingController(cfg)
    h, psi = height_m, 0.0
    pos = np.array([offset_px[1] * h / FX_PX, -offset_px[0] * h / FX_PX])  # [north, east]
    vel, vz, yaw_rate = np.zeros(2), 0.0, 0.0
    active = None
    out = []
    substeps = 10
    for k in range(int(duration_s / FRAME_S)):
        t_ns = T0_NS + k * int(FRAME_S * 1e9)
        d = -pos
        fwd = math.cos(psi) * d[0] + math.sin(psi) * d[1]
        rgt = -math.sin(psi) * d[0] + math.cos(psi) * d[1]
        size = FX_PX * 1.0 / h
        x = W_PX / 2 + FX_PX * rgt / h + rng.normal(0.0, noise_px)
        y = H_PX / 2 - FX_PX * fwd / h + rng.normal(0.0, noise_px)
        tr = TrackInput(t_ns, TrackStatus.TRACKING, x, y, size, size if square else size + 20,
                        fold(pad_yaw_rad - psi), W_PX, H_PX)
        cmd = ctrl.update(FRAME_S if k else 0.0,
                          LandingInputs(t_ns, tr, VehicleInput(t_ns, h, True)))
        out.append((k * FRAME_S, W_PX / 2 - x, H_PX / 2 - y, tr.theta_rad, h, cmd.mode))
        if cmd.mode is SetpointMode.LAND:
            break
        for _ in range(substeps):
            dt = FRAME_S / substeps
            if active is not None:
                c, s = math.cos(psi), math.sin(psi)
                v_cmd = np.array([c * active.vx_body_mps - s * active.vy_body_mps,
                                  s * active.vx_body_mps + c * active.vy_body_mps])
                vel += (v_cmd - vel) * dt / LAG_S
                vz += (active.vz_body_mps - vz) * dt / LAG_S
                yaw_rate += (active.yaw_rate_radps - yaw_rate) * dt / LAG_S
            pos += vel * dt
            h -= vz * dt
            psi += yaw_rate * dt
        active = cmd
    return out


@pytest.mark.parametrize("preset", ["p", "pd", "pid"])
@pytest.mark.parametrize("height_m", [4.0, 1.5])
def test_closed_loop_centres_without_oscillation(preset: str, height_m: float) -> None:
    log = fly(config(preset=PRESETS[preset]), height_m, (150.0, -60.0), 20.0, square=False)
    e = np.array([(r[1], r[2]) for r in log])
    err = np.hypot(e[:, 0], e[:, 1])
    settled = np.flatnonzero(err > 5.0)
    t_settle = log[settled[-1] + 1][0] if settled.size else 0.0
    assert t_settle < 8.0, f"{preset} at {height_m} m: still > 5 px at {t_settle:.1f} s"
    # initial e_x < 0 (pad right of centre): overshoot means e_x > 0 afterwards
    assert e[:, 0].max() < 8.0, f"overshoot {e[:, 0].max():.1f} px"
    assert err[-100:].max() < 5.0  # no sustained oscillation over the last 5 s
    assert abs(log[-1][3]) < 0.02  # aligned with the pad


def test_closed_loop_unscaled_gains_oscillate_low() -> None:
    """Why height scaling is on by default: 4 m gains at 0.8 m overshoot several times."""
    low = {"land_height_m": 0.1}
    scaled = fly(config(preset=PRESETS["p"], **low), 0.8, (100.0, 0.0), 10.0, square=False)
    raw = fly(config(preset=PRESETS["p"], height_scaled_gains=False, **low), 0.8,
              (100.0, 0.0), 10.0, square=False)
    assert max(r[1] for r in scaled) < 5.0
    assert max(r[1] for r in raw) > 15.0


@pytest.mark.parametrize("preset", ["p", "pd", "pid"])
def test_closed_loop_lands_on_the_pad(preset: str) -> None:
    log = fly(config(preset=PRESETS[preset]), 4.0, (150.0, -60.0), 60.0, square=True)
    t, e_x, e_y, _, h, mode = log[-1]
    assert mode is SetpointMode.LAND, f"no landing after {t:.0f} s at {h:.2f} m"
    assert h <= 0.6 + 0.3 + 1e-6 and math.hypot(e_x, e_y) < 20.0
    assert abs(log[-1][3]) < 0.05  # heading aligned at hand-over
    assert t < 30.0
    heights = [r[4] for r in log]
    assert all(b <= a + 1e-9 for a, b in zip(heights, heights[1:], strict=False))  # never climbs
