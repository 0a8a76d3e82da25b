"""The scenario's world: latency, estimator, rangefinder, platform, occlusion, moving pad, seeds.

Truth comes from hand calculations on the configured numbers and from the world's geometry
(projection of known corners), never from the code under test's own outputs.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest
from pydantic import ValidationError
from pymavlink.dialects.v20 import common as mavlink

from schemas import Header
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.sim.camera_model import make_intrinsics, pad_corners_px
from services.sim.dynamics import VehicleState
from services.sim.px4 import LOCKSTEP_NAME, Px4Params
from services.sim.scenario import (
    SCENARIOS,
    EstimatorConfig,
    RangefinderConfig,
    build_world,
    scenario,
)
from services.sim.sensors import Estimator, Rangefinder
from services.sim.settings import SimSettings
from services.sim.world import place
from tests.conftest import REPO

NAN = math.nan
GCS = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
VEL_YAWRATE = 0x05C7
PERIOD_S = 0.05
PAD = load_pad(DEFAULT_PAD_PATH)
# Armable at once (the stand-in, like PX4, refuses to arm until its estimator is ready).
NO_EKF_WAIT = Px4Params(estimator_ready_s=0.0)


def _rx(msg):
    """Pack and re-parse, as off the wire."""
    return mavlink.MAVLink(None).parse_buffer(msg.pack(GCS))[0]


def _command(world, cmd: int, *params: float) -> int:
    p = [*params, *([NAN] * (7 - len(params)))]
    replies = world.px4.handle(_rx(GCS.command_long_encode(1, 1, cmd, 0, *p)), world.time_s)
    return replies[0].result


def _setpoint(world, stamp_ms: int, vx: float = 0.0, vz: float = 0.0, sender=GCS) -> None:
    msg = sender.set_position_target_local_ned_encode(
        stamp_ms, 1, 1, mavlink.MAV_FRAME_BODY_NED, VEL_YAWRATE, 0, 0, 0, vx, 0, vz, 0, 0, 0, 0, 0)
    world.px4.handle(mavlink.MAVLink(None).parse_buffer(msg.pack(sender))[0], world.time_s)


def _airborne(name: str = "ideal", overrides: dict | None = None, seed: int = 1, height_m=3.0):
    """A world of the scenario with the vehicle hovering at ``height_m`` in AUTO.LOITER."""
    world = build_world(scenario(name, {"start.offset_ne_m": [0.0, 0.0],
                                        "start.vehicle_yaw_rad": 0.0, **(overrides or {})}),
                        PAD, seed, NO_EKF_WAIT)
    # padland's gateway asks for lockstep: the sim's control latency applies to its setpoints
    world.px4.handle(_rx(GCS.named_value_int_encode(0, LOCKSTEP_NAME, 1)), world.time_s)
    assert _command(world, 400, 1.0) == 0
    assert _command(world, 22, *[NAN] * 6, 488.0 + height_m) == 0
    t = 0.0
    while world.px4.flight_mode.value != "AUTO.LOITER" or t < 6.0:
        t += PERIOD_S
        world.advance_to(t)
        assert t < 30
    return world


def _frames(world, seconds: float, **setpoint):
    """Step frames answering each with a setpoint stamped with the frame (the lockstep way)."""
    out = []
    for _ in range(round(seconds / PERIOD_S)):
        t = world.time_s + PERIOD_S
        world.advance_to(t)
        _setpoint(world, round(t * 1000), **setpoint)
        out.append(world.state.copy())
    return out


def _offboard(world) -> None:
    _setpoint(world, round(world.time_s * 1000))
    assert _command(world, 176, 1, 6, 0) == 0


def test_a_command_acts_at_its_stamp_plus_the_latency() -> None:
    world = _airborne("ideal", {"latency.control_s": 0.15})
    _offboard(world)
    _frames(world, 1.0)
    stamp_s = round(world.time_s, 3)
    _setpoint(world, round(stamp_s * 1000), vx=1.0)  # answered at the frame's own time
    speeds = []
    for _ in range(40):
        world.advance_to(world.time_s + 0.01)
        speeds.append((round(world.time_s, 3), world.state.velocity_ned_mps[0]))
    moving = [t for t, v in speeds if v > 1e-9]
    # Acts at stamp + 0.15 s: the first 10 ms step after it is the first that moves.
    assert moving[0] == pytest.approx(stamp_s + 0.15 + 0.01, abs=1e-6)
    assert all(v == 0.0 for t, v in speeds if t <= stamp_s + 0.15 + 1e-9)


def _first_moving_s(world, steps: int = 40) -> float | None:
    for _ in range(steps):
        world.advance_to(world.time_s + 0.01)
        if world.state.velocity_ned_mps[0] > 1e-9:
            return round(world.time_s, 3)
    return None


def test_another_clients_setpoints_act_on_receipt_despite_the_latency() -> None:
    """The latency models padland's pipeline (stamped with its frame's sim time); MAVSDK's or a
    GCS's time_boot_ms is its own clock, and PX4 acts on receipt."""
    world = _airborne("ideal", {"latency.control_s": 0.15})
    _offboard(world)
    _frames(world, 1.0)
    world.advance_to(world.time_s + 0.2)  # the pipeline's last (hover) setpoint has acted
    other = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    t0 = round(world.time_s, 3)
    _setpoint(world, 5_000_000, vx=1.0, sender=other)  # a stamp from another clock
    assert _first_moving_s(world) == pytest.approx(t0 + 0.01, abs=1e-6)


def test_an_older_or_repeated_pipeline_setpoint_does_not_displace_the_newest() -> None:
    """A: vx 1, then B: stop, then A again (the gateway's repeat racing B): B still acts, at
    its stamp + the latency; A acts at its own."""
    world = _airborne("ideal", {"latency.control_s": 0.15})
    _offboard(world)
    _frames(world, 1.0)
    t_a = round(world.time_s, 3)
    _setpoint(world, round(t_a * 1000), vx=1.0)
    world.advance_to(world.time_s + 0.05)
    t_b = round(world.time_s, 3)
    _setpoint(world, round(t_b * 1000), vx=0.0)
    _setpoint(world, round(t_a * 1000), vx=1.0)  # older than B: keeps offboard alive only
    _setpoint(world, round(t_b * 1000), vx=0.0)  # B repeated: the same
    speeds = []
    for _ in range(60):
        world.advance_to(world.time_s + 0.01)
        speeds.append((round(world.time_s, 3), world.state.velocity_ned_mps[0]))
    # A acts from t_a + 0.15, B from t_b + 0.15 (hand calculation): moving between, slowing after.
    assert all(v == 0.0 for t, v in speeds if t <= t_a + 0.15 + 1e-9)
    v_at_b = max(v for t, v in speeds if t <= t_b + 0.15 + 1e-9)
    assert v_at_b > 0.05
    assert speeds[-1][1] < 0.5 * v_at_b  # B stopped it; a displaced B would keep it at 1 m/s
    assert world.px4.counters["setpoints_repeated"] == 2


def test_without_latency_a_command_acts_at_once() -> None:
    world = _airborne("ideal")
    _offboard(world)
    _setpoint(world, round(world.time_s * 1000), vx=1.0)
    world.advance_to(world.time_s + 0.01)
    assert world.state.velocity_ned_mps[0] > 0


def test_estimator_noise_drift_and_latency_statistics() -> None:
    state = VehicleState(position_ned_m=np.array([1.0, 2.0, -3.0]),
                         velocity_ned_mps=np.array([0.5, 0.0, 0.0]))
    noisy = Estimator(EstimatorConfig(0.0, 0.05, 0.1, 0.0, 0.0), 4)
    reports = [noisy.report(0.0, state) for _ in range(4000)]
    pos = np.array([r[0] for r in reports])
    vel = np.array([r[1] for r in reports])
    assert pos.mean(axis=0) == pytest.approx([1.0, 2.0, -3.0], abs=0.005)
    assert pos.std(axis=0) == pytest.approx([0.05] * 3, rel=0.05)
    assert vel.std(axis=0) == pytest.approx([0.1] * 3, rel=0.05)
    # Random walk: after T s the drift has std sigma sqrt(T) (xy and z apart).
    finals = []
    for seed in range(300):
        est = Estimator(EstimatorConfig(0.0, 0.0, 0.0, 0.02, 0.01), seed)
        for _ in range(100):
            est.step(0.0, 0.1, state)
        finals.append(est.drift_ned_m)
    std = np.array(finals).std(axis=0)
    assert std == pytest.approx([0.02 * math.sqrt(10.0)] * 2 + [0.01 * math.sqrt(10.0)], rel=0.12)
    # Latency: a vehicle moving at 0.5 m/s is reported where it was 0.2 s ago.
    late = Estimator(EstimatorConfig(0.2, 0.0, 0.0, 0.0, 0.0), 1)
    for k in range(1, 101):
        state.position_ned_m = np.array([0.5 * k * 0.01, 0.0, -3.0])
        late.step(k * 0.01, 0.01, state)
    assert late.report(1.0, state)[0][0] == pytest.approx(0.5 * 0.8, abs=1e-9)


def test_loiter_and_land_hold_the_estimate_not_the_truth() -> None:
    world = _airborne("ideal")
    hold = world.state.position_ned_m[:2].copy()
    world.px4.estimator.drift_ned_m = np.array([0.3, -0.2, 0.0])  # the EKF is now off by this
    for _ in range(200):
        world.advance_to(world.time_s + PERIOD_S)
    # Believing itself at truth + drift, it holds truth = hold - drift.
    assert world.state.position_ned_m[:2] == pytest.approx(hold - [0.3, -0.2], abs=0.005)
    assert _command(world, 21) == 0
    while not world.state.on_ground:
        world.advance_to(world.time_s + PERIOD_S)
    assert world.state.position_ned_m[:2] == pytest.approx(hold - [0.3, -0.2], abs=0.005)


def test_drift_moves_the_vehicle_in_loiter() -> None:
    world = _airborne("ideal", {"estimator.drift_xy_m_per_sqrt_s": 0.05}, seed=3)
    start = world.state.position_ned_m[:2].copy()
    drift_start = world.px4.estimator.drift_ned_m[:2].copy()
    for _ in range(400):
        world.advance_to(world.time_s + PERIOD_S)
    moved = world.state.position_ned_m[:2] - start
    drift = world.px4.estimator.drift_ned_m[:2] - drift_start
    assert np.linalg.norm(drift) > 0.1
    assert moved == pytest.approx(-drift, abs=0.1)  # P hold lags a random walk by ~5 cm


def test_rangefinder_limits_noise_and_tilt() -> None:
    cfg = RangefinderConfig(noise_m=0.0, min_m=0.2, max_m=8.0)
    ranger = Rangefinder(cfg, 1)
    state = VehicleState(position_ned_m=np.array([0.0, 0.0, -3.0]))
    assert ranger.read(state).distance_m == pytest.approx(3.0) and ranger.read(state).valid
    state.roll_rad, state.pitch_rad = math.radians(10.0), math.radians(-15.0)
    # The body down axis makes cos(roll) cos(pitch) with the vertical.
    want = 3.0 / (math.cos(math.radians(10.0)) * math.cos(math.radians(15.0)))
    assert ranger.read(state).distance_m == pytest.approx(want, rel=1e-9)
    state.roll_rad = state.pitch_rad = 0.0
    for z, below in ((-0.1, True), (-9.0, False)):
        state.position_ned_m[2] = z
        r = ranger.read(state)
        assert not r.valid
        assert (r.distance_m < cfg.min_m) if below else (r.distance_m > cfg.max_m)
    noisy = Rangefinder(RangefinderConfig(noise_m=0.03), 2)
    state.position_ned_m[2] = -2.0
    d = np.array([noisy.read(state).distance_m for _ in range(3000)])
    assert d.mean() == pytest.approx(2.0, abs=0.003) and d.std() == pytest.approx(0.03, rel=0.06)


def test_distance_sensor_and_attitude_go_out_over_mavlink() -> None:
    world = _airborne("default", {"wind.mean_mps": 3.0, "wind.turbulence_w20_mps": 0.0,
                                  "rangefinder.noise_m": 0.0}, height_m=3.0)
    msgs = {m.get_type(): mavlink.MAVLink(None).parse_buffer(m.pack(world.px4.mav))[0]
            for m in world.px4.due(world.time_s + 1.0)}
    att, dist = msgs["ATTITUDE"], msgs["DISTANCE_SENSOR"]
    s = world.state
    assert att.roll == pytest.approx(s.roll_rad, abs=1e-6) and abs(att.roll) > math.radians(3)
    assert att.pitch == pytest.approx(s.pitch_rad, abs=1e-6)
    want_cm = round(100 * world.height_agl_m() / (math.cos(s.roll_rad) * math.cos(s.pitch_rad)))
    assert dist.current_distance == pytest.approx(want_cm, abs=1)
    assert dist.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270
    assert (dist.min_distance, dist.max_distance, dist.signal_quality) == (10, 1200, 100)
    ideal = _airborne("ideal")
    assert "DISTANCE_SENSOR" not in {m.get_type() for m in ideal.px4.due(ideal.time_s + 1.0)}


def test_the_pad_on_a_platform_is_landed_on_and_measured_to() -> None:
    world = _airborne("ideal", {"pad.elevation_m": 0.8, "rangefinder.enabled": True,
                                "rangefinder.noise_m": 0.0}, height_m=3.0)
    h = -world.state.position_ned_m[2]
    gt = world.ground_truth(Header(vehicle="uav1", stamp_ns=0))
    assert gt.pad_position_ned_m[2] == pytest.approx(-0.8)
    assert gt.height_agl_m == pytest.approx(h - 0.8)  # the platform is below the vehicle
    assert world.px4.rangefinder.read(world.state).distance_m == pytest.approx(h - 0.8)
    assert _command(world, 21) == 0  # land
    while not world.state.on_ground:
        world.advance_to(world.time_s + PERIOD_S)
        assert world.time_s < 60
    assert world.state.position_ned_m[2] == pytest.approx(-0.8)
    # Beside the platform the ground is 0.8 m further down.
    assert world.surface_z_m(3.0, 3.0) == 0.0


def test_occlusion_hides_the_pad_and_the_truth_says_so() -> None:
    world = _airborne("ideal", {"pad.occlusion_start_s": 7.0, "pad.occlusion_duration_s": 2.0},
                      height_m=3.0)
    detector = cv2_template_score(world)
    seen = {}
    for t in (6.5, 7.0, 8.95, 9.0):
        world.advance_to(t)
        gt = world.ground_truth(Header(vehicle="uav1", stamp_ns=0))
        seen[t] = (gt.pad_visible_fraction, gt.pad_in_view, detector(world.render()))
    assert seen[6.5][:2] == (1.0, True) and seen[9.0][:2] == (1.0, True)
    assert seen[7.0][:2] == (0.0, False) and seen[8.95][:2] == (0.0, False)
    # The pad's pattern is where the truth puts it, except while it is hidden.
    assert min(seen[6.5][2], seen[9.0][2]) > 0.8 and max(seen[7.0][2], seen[8.95][2]) < 0.1
    half = _airborne("ideal", {"pad.occlusion_start_s": 0.0, "pad.occlusion_duration_s": 100.0,
                               "pad.occlusion_fraction": 0.5})
    gt = half.ground_truth(Header(vehicle="uav1", stamp_ns=0))
    assert gt.pad_visible_fraction == 0.5 and gt.pad_in_view


def cv2_template_score(world):
    """Normalised cross-correlation of the pad's projected patch with the level pad image."""
    def score(image: np.ndarray) -> float:
        gt = world.ground_truth(Header(vehicle="uav1", stamp_ns=0))
        corners = np.array(gt.pad_corners_px, np.float32)
        side = 64
        dst = np.array([[0, 0], [side, 0], [side, side], [0, side]], np.float32)
        patch = cv2.warpPerspective(image, cv2.getPerspectiveTransform(corners, dst),
                                    (side, side))
        ref = cv2.resize(PAD, (side, side), interpolation=cv2.INTER_AREA)
        a = patch.astype(float).ravel() - patch.mean()
        b = ref.astype(float).ravel() - ref.mean()
        return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-9))

    return score


def test_the_pad_moves_as_configured() -> None:
    world = _airborne("ideal", {"pad.motion": "linear", "pad.velocity_ne_mps": [0.3, -0.1]})
    p0 = np.array(world.placement.pad_position_ned_m)
    assert world.pad_position_ned_m == pytest.approx(p0 + [0.3 * world.time_s,
                                                           -0.1 * world.time_s, 0.0])
    circle = _airborne("ideal", {"pad.motion": "circle", "pad.circle_radius_m": 2.0,
                                 "pad.circle_speed_mps": 0.5, "pad.motion_start_s": 1.0})
    angle = 0.5 * (circle.time_s - 1.0) / 2.0
    want = p0 + 2.0 * np.array([math.cos(angle) - 1.0, math.sin(angle), 0.0])
    assert circle.pad_position_ned_m == pytest.approx(want)


def test_scenarios_overrides_and_clear_errors() -> None:
    assert {"ideal", "default", "windy", "low-light", "occluded", "moving", "far-start",
            "elevated-pad"} <= set(SCENARIOS)
    windy = scenario("windy", {"wind.mean_mps": 5, "camera.distortion": []})
    assert windy.wind.mean_mps == 5.0 and windy.camera.distortion == ()
    assert windy.wind.turbulence_w20_mps == SCENARIOS["windy"].wind.turbulence_w20_mps
    for bad, words in (({"wind.gust": 1}, "wind.gust"), ({"wnd.mean_mps": 1}, "wnd.mean_mps"),
                       ({"wind.mean_mps": "fast"}, "number"), ({"wind.mean_mps": -1}, "mean_mps"),
                       ({"pad.motion": "zigzag"}, "one of")):
        with pytest.raises(ValueError, match=words):
            scenario("default", bad)
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        scenario("nope")


def test_far_start_puts_the_pad_at_the_edge_of_the_start_view_or_beyond() -> None:
    scn = scenario("far-start")
    cam, start = scn.camera, scn.start
    k = make_intrinsics(cam.width_px, cam.height_px, cam.hfov_rad)
    outside = 0
    for seed in range(50):
        p = place(seed, start.offset_max_m, offset_min_m=start.offset_min_m)
        n, e, _ = p.pad_position_ned_m
        assert 4.0 - 1e-9 <= math.hypot(n, e) <= 6.5 + 1e-9
        corners = pad_corners_px(np.array([0.0, 0.0, -start.height_m]), p.vehicle_yaw_rad,
                                 np.array(p.pad_position_ned_m), p.pad_yaw_rad, scn.pad.size_m,
                                 intrinsics=k)
        inside = (corners[:, 0] >= 0) & (corners[:, 0] <= cam.width_px) & (
            corners[:, 1] >= 0) & (corners[:, 1] <= cam.height_px)
        outside += not inside.all()
    assert 30 <= outside < 50  # 38 of 50: from 3.5 m the view is about +-5.4 m x +-4.1 m


def test_same_seed_same_world_other_seed_other_world() -> None:
    def run(seed: int) -> tuple[bytes, tuple]:
        world = _airborne("default", seed=seed)
        images = b""
        for _ in range(10):
            world.advance_to(world.time_s + PERIOD_S)
            shot = world.shoot(round(world.time_s * 1e9))
            images += b"" if shot.image is None else shot.image.tobytes()[::97]
        return images, tuple(world.state.position_ned_m)

    a, b, c = run(5), run(5), run(6)
    assert a == b and a != c


def test_up_refuses_an_unknown_scenario_with_exit_2() -> None:
    proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "--scenario", "stormy"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "unknown scenario 'stormy'" in proc.stderr and "windy" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_sim_settings_name_the_bad_scenario_key() -> None:
    assert SimSettings(scenario="windy").world_scenario().wind.mean_mps == 3.0
    with pytest.raises(ValidationError, match="wind.speed"):
        SimSettings(scenario="windy", scenario_overrides={"wind.speed": 3})


def test_motion_blur_is_the_image_motion_over_the_exposure() -> None:
    world = _airborne("default", {"wind.mean_mps": 0.0, "wind.turbulence_w20_mps": 0.0,
                                  "camera.exposure_s": 0.01, "camera.lever_arm_frd_m": [0, 0, 0]})
    s = world.state
    s.position_ned_m[:] = [0.0, 0.0, -2.0]
    s.velocity_ned_mps[:] = [2.0, 0.0, 0.0]  # north = forward (yaw 0)
    s.roll_rad = s.pitch_rad = s.roll_rate_radps = s.pitch_rate_radps = s.yaw_rate_radps = 0.0
    # Flying forward, the ground slides towards the image bottom (y = back): f v T / h (the
    # lens distortion changes it by 3e-6 this close to the centre).
    k = world.intrinsics
    assert world._blur_px() == pytest.approx((0.0, k.fy_px * 2.0 * 0.01 / 2.0), rel=1e-5)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_flies_renders_and_tells_the_truth(name: str) -> None:
    # The pad 0.36 m from home: the hovering vehicle is over it (inside its inscribed circle).
    world = _airborne(name, {"start.offset_ne_m": [0.3, -0.2]}, height_m=3.0)
    cam = SCENARIOS[name].camera
    for _ in range(6):
        world.advance_to(world.time_s + PERIOD_S)
        t_ns = round(world.time_s * 1e9)
        shot = world.shoot(t_ns)
        assert abs(shot.stamp_ns - t_ns) <= 3 * cam.stamp_jitter_s * 1e9 + 1
        if shot.image is not None:
            assert shot.image.shape == (cam.height_px, cam.width_px, 3)
        gt = world.ground_truth(Header(vehicle="uav1", stamp_ns=shot.stamp_ns))
        # Height above the pad (the platform when elevated; the ground is the pad's plane else).
        assert gt.height_agl_m == pytest.approx(
            gt.pad_position_ned_m[2] - gt.vehicle_position_ned_m[2], abs=1e-9)
        if SCENARIOS[name].estimator.velocity_bias_mps == 0.0:
            assert gt.pad_in_view and gt.pad_visible_fraction == 1.0
        else:  # LOITER holds a wandering estimate: the pad may have left the view
            corners = np.asarray(gt.pad_corners_px)
            assert gt.pad_in_view == bool(np.all((corners >= 0) & (corners <= (
                cam.width_px, cam.height_px))))


def test_estimator_velocity_bias_is_gauss_markov_and_integrates_into_the_position() -> None:
    """``velocity_bias_mps``: stationary std sigma, autocorrelation exp(-lag / tau) (the exact
    discretisation of a first-order Gauss-Markov process); the position estimate runs away by
    the bias times dt; reports carry it."""
    state = VehicleState(position_ned_m=np.array([0.0, 0.0, -3.0]),
                         velocity_ned_mps=np.array([0.4, -0.1, 0.0]))
    sigma, tau, dt = 0.25, 3.0, 0.05
    cfg = EstimatorConfig(0.0, 0.0, 0.0, 0.0, 0.0, velocity_bias_mps=sigma,
                          velocity_bias_tau_s=tau)
    series = []
    for seed in range(40):
        est = Estimator(cfg, seed)
        b = []
        for k in range(1200):  # 60 s
            before = est.drift_ned_m.copy()
            est.step(k * dt, dt, state)
            assert est.drift_ned_m - before == pytest.approx(est.velocity_bias_ned_mps * dt)
            b.append(est.velocity_bias_ned_mps[:2].copy())
        assert est.velocity_bias_ned_mps[2] == 0.0
        pos, vel = est.report(60.0, state)
        assert vel == pytest.approx(state.velocity_ned_mps + est.velocity_bias_ned_mps)
        assert pos == pytest.approx(state.position_ned_m + est.drift_ned_m)
        series.append(np.array(b))
    x = np.concatenate([s[:, 0] for s in series] + [s[:, 1] for s in series])
    assert x.std() == pytest.approx(sigma, rel=0.1)
    lag = int(tau / dt)
    pairs = np.concatenate([np.stack([s[:-lag, i], s[lag:, i]]) for s in series for i in (0, 1)],
                           axis=1)
    assert np.corrcoef(pairs)[0, 1] == pytest.approx(math.exp(-1.0), abs=0.08)


def test_with_a_velocity_bias_the_autopilot_flies_the_command_minus_the_bias() -> None:
    world = _airborne("ideal", {"estimator.velocity_bias_mps": 0.2})
    est = world.px4.estimator
    _offboard(world)
    est.velocity_bias_ned_mps[:] = (0.15, -0.1, 0.0)
    est.config = dataclasses.replace(est.config, velocity_bias_tau_s=1e9)  # hold it still
    for _ in range(60):  # 3 s of a zero-velocity setpoint, re-sent every frame
        _setpoint(world, round(world.time_s * 1000))
        world.advance_to(world.time_s + PERIOD_S)
    # The autopilot believes it stands still; truly it moves at minus the bias.
    assert world.state.velocity_ned_mps[:2] == pytest.approx([-0.15, 0.1], abs=0.01)
