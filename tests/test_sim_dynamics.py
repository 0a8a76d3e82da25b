"""Sim vehicle dynamics: first-order velocity lags, free fall, ground contact, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.dynamics import (
    GRAVITY_MPS2,
    Dynamics,
    DynamicsParams,
    VehicleState,
    VelocityCommand,
)


def _airborne(z_m: float = -5.0, yaw_rad: float = 0.0, armed: bool = True) -> Dynamics:
    return Dynamics(DynamicsParams(), VehicleState(position_ned_m=np.array([0.0, 0.0, z_m]),
                                                   yaw_rad=yaw_rad, armed=armed))


def test_step_response_reaches_63_percent_at_tau() -> None:
    dyn = _airborne()
    tau = dyn.params.tau_xy_s
    dyn.step(tau, VelocityCommand(vx_mps=2.0, body=True))
    assert dyn.state.velocity_ned_mps[0] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=1e-3)
    dyn.step(5 * tau, VelocityCommand(vx_mps=2.0, body=True))
    assert dyn.state.velocity_ned_mps[0] == pytest.approx(2.0, rel=0.01)
    dyn = _airborne()
    dyn.step(dyn.params.tau_z_s, VelocityCommand(vz_mps=-1.0))
    assert dyn.state.velocity_ned_mps[2] == pytest.approx(-(1 - math.exp(-1)), rel=1e-3)
    dyn.step(dyn.params.tau_yaw_s, VelocityCommand(yaw_rate_radps=0.5))
    assert dyn.state.yaw_rate_radps == pytest.approx(0.5 * (1 - math.exp(-1)), rel=1e-3)


def test_body_command_is_rotated_by_yaw() -> None:
    dyn = _airborne(yaw_rad=math.pi / 2)  # facing east
    for _ in range(40):
        dyn.step(0.05, VelocityCommand(vx_mps=1.0, vy_mps=0.0, body=True))
    v = dyn.state.velocity_ned_mps
    assert v[1] == pytest.approx(1.0, abs=0.01) and abs(v[0]) < 1e-6
    assert dyn.state.position_ned_m[1] > 1.5


def test_speed_limits() -> None:
    dyn = _airborne(z_m=-50.0)
    for _ in range(100):
        dyn.step(0.05, VelocityCommand(vx_mps=50.0, vy_mps=50.0, vz_mps=-50.0))
    v = dyn.state.velocity_ned_mps
    assert math.hypot(v[0], v[1]) == pytest.approx(dyn.params.max_speed_xy_mps, rel=1e-3)
    assert v[2] == pytest.approx(-dyn.params.max_speed_up_mps, rel=1e-3)


def test_free_fall_when_disarmed_in_the_air() -> None:
    dyn = _airborne(z_m=-20.0, armed=False)
    dyn.step(1.0, VelocityCommand(vz_mps=-3.0))  # commands do nothing without motors
    assert dyn.state.velocity_ned_mps[2] == pytest.approx(GRAVITY_MPS2, rel=1e-6)
    assert dyn.state.position_ned_m[2] == pytest.approx(-20.0 + 0.5 * GRAVITY_MPS2, abs=0.03)
    assert not dyn.state.on_ground
    dyn.step(3.0)
    assert dyn.state.on_ground and dyn.state.position_ned_m[2] == 0.0
    assert not np.any(dyn.state.velocity_ned_mps)


def test_ground_contact_stops_and_never_goes_below() -> None:
    dyn = _airborne(z_m=-0.5)
    for _ in range(60):
        dyn.step(0.05, VelocityCommand(vx_mps=0.3, vz_mps=1.0, yaw_rate_radps=0.4, body=True))
        assert dyn.state.position_ned_m[2] <= 0.0
    assert dyn.state.on_ground
    assert not np.any(dyn.state.velocity_ned_mps) and dyn.state.yaw_rate_radps == 0.0
    # Pressed down on the ground it stays put; a climb command lifts it off.
    x_before = dyn.state.position_ned_m.copy()
    dyn.step(1.0, VelocityCommand(vx_mps=1.0, vz_mps=0.5, body=True))
    assert np.array_equal(dyn.state.position_ned_m, x_before)
    dyn.step(1.0, VelocityCommand(vz_mps=-1.0))
    assert not dyn.state.on_ground and dyn.state.position_ned_m[2] < -0.3


def test_no_motion_on_the_ground_while_disarmed() -> None:
    dyn = Dynamics()
    dyn.step(2.0, VelocityCommand(vx_mps=1.0, vz_mps=-2.0, yaw_rate_radps=1.0))
    assert dyn.state.on_ground and not np.any(dyn.state.position_ned_m)
    assert dyn.state.yaw_rad == 0.0


def test_deterministic() -> None:
    def fly() -> list[np.ndarray]:
        rng = np.random.default_rng(11)
        dyn = _airborne()
        out = []
        for _ in range(200):
            cmd = VelocityCommand(*rng.uniform(-2, 2, size=3), rng.uniform(-1, 1), body=True)
            dyn.step(0.05, cmd)
            out.append(np.r_[dyn.state.position_ned_m, dyn.state.velocity_ned_mps,
                             dyn.state.yaw_rad])
        return out

    assert all(np.array_equal(a, b) for a, b in zip(fly(), fly(), strict=True))


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="tau_xy_s"):
        DynamicsParams(tau_xy_s=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        Dynamics().step(float("nan"))


# -- attitude, drag, wind (truth: hand calculations from the model's physics) ----------------


def _realistic(**kw) -> DynamicsParams:
    base = dict(attitude_tau_s=0.12, max_tilt_rad=math.radians(35.0), drag_linear_1ps=0.3,
                drag_quadratic_1pm=0.02, vel_i_gain_1ps2=0.4)
    return DynamicsParams(**(base | kw))


class _SteadyWind:
    def __init__(self, ned_mps: tuple[float, float, float]) -> None:
        self.ned = np.array(ned_mps)

    def advance(self, dt_s: float) -> np.ndarray:
        return self.ned.copy()


def test_tilt_follows_a_saturated_setpoint_with_the_attitude_time_constant() -> None:
    params = _realistic(drag_linear_1ps=0.0, drag_quadratic_1pm=0.0, vel_i_gain_1ps2=0.0)
    dyn = Dynamics(params, VehicleState(position_ned_m=np.array([0.0, 0.0, -20.0]), armed=True))
    cmd = VelocityCommand(vx_mps=12.0, body=True)  # 12 / 0.35 s = 34 m/s^2: beyond the limit
    dyn.step(params.attitude_tau_s, cmd)
    # tan(tilt) = tan(35 deg) (1 - e^-1) after one time constant; forward is nose down.
    assert math.tan(-dyn.state.pitch_rad) == pytest.approx(
        math.tan(math.radians(35.0)) * (1 - math.exp(-1)), rel=1e-3)
    assert dyn.state.roll_rad == pytest.approx(0.0, abs=1e-12)
    dyn.step(1.0, cmd)
    assert -dyn.state.pitch_rad == pytest.approx(math.radians(35.0), rel=1e-4)
    # At the limit the horizontal acceleration is g tan(35 deg) (no drag, height held).
    dyn.step(0.05, cmd)
    assert dyn.state.accel_ned_mps2[0] == pytest.approx(GRAVITY_MPS2 * math.tan(
        math.radians(35.0)), rel=0.01)


def test_drag_sets_the_terminal_speed_without_integral_action() -> None:
    params = _realistic(vel_i_gain_1ps2=0.0)
    dyn = Dynamics(params, VehicleState(position_ned_m=np.array([0.0, 0.0, -20.0]), armed=True))
    for _ in range(400):
        dyn.step(0.05, VelocityCommand(vx_mps=2.0, vz_mps=0.0))
    # Steady: (2 - v) / tau = (c1 + c2 v) v  ->  c2 v^2 + (c1 + 1/tau) v - 2/tau = 0.
    a, b, c = 0.02, 0.3 + 1 / 0.35, -2.0 / 0.35
    v = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert dyn.state.velocity_ned_mps[0] == pytest.approx(v, rel=1e-3)
    assert v < 1.85  # drag costs more than 7 % of the commanded speed


def test_hovering_in_wind_leans_into_it_and_holds_with_integral_action() -> None:
    params = _realistic()
    wind = _SteadyWind((0.0, 3.0, 0.0))  # blowing towards the east
    dyn = Dynamics(params, VehicleState(position_ned_m=np.array([0.0, 0.0, -10.0]), armed=True),
                   wind=wind)
    for _ in range(1200):
        dyn.step(0.05, VelocityCommand())
    drag_mps2 = (0.3 + 0.02 * 3.0) * 3.0  # at zero ground speed the airspeed is the wind
    assert dyn.state.roll_rad == pytest.approx(-math.atan(drag_mps2 / GRAVITY_MPS2), abs=1e-3)
    assert np.linalg.norm(dyn.state.velocity_ned_mps) < 1e-3
    assert abs(dyn.state.pitch_rad) < 1e-6


def test_ideal_params_keep_the_exact_first_order_lag() -> None:
    dyn = _airborne()
    dyn.step(0.35, VelocityCommand(vy_mps=1.0))
    assert dyn.state.velocity_ned_mps[1] == pytest.approx(1 - math.exp(-1), rel=1e-9)
