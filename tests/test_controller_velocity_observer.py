"""The velocity observer: the autopilot's velocity error over the pad, from image offsets.

Truth: a vehicle moved by hand calculation over a static (or moving) pad; the observer sees
only the pad's offsets (with noise) and the autopilot's estimated velocity.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.controller.velocity_observer import VelocityObserver

FRAME_NS = 50_000_000  # 20 Hz


def run(obs: VelocityObserver, seconds: float, v_true, bias, pad_v=(0.0, 0.0),
        noise_m: float = 0.0, seed: int = 3, t0_ns: int = 0) -> int:
    """Fly ``seconds``: vehicle at v_true(t), the estimate v_true + bias(t), pad at pad_v."""
    rng = np.random.default_rng(seed)
    vehicle, pad = np.zeros(2), np.array([1.0, -0.5])
    t_ns = t0_ns
    for _ in range(int(seconds * 20)):
        t_s = t_ns / 1e9
        offset = pad - vehicle + rng.normal(0.0, noise_m, 2)
        v, b = np.asarray(v_true(t_s)), np.asarray(bias(t_s))
        obs.update(t_ns, (float(offset[0]), float(offset[1])), (float(v[0] + b[0]),
                                                              float(v[1] + b[1])))
        vehicle += v * 0.05
        pad += np.asarray(pad_v) * 0.05
        t_ns += FRAME_NS
    return t_ns


def test_the_correction_converges_to_the_autopilot_velocity_error() -> None:
    obs = VelocityObserver(tau_s=0.1)
    run(obs, 2.0, lambda t: (0.2 * math.sin(t), 0.1), lambda t: (0.15, -0.1), noise_m=0.002)
    assert obs.north_mps == pytest.approx(0.15, abs=0.03)
    assert obs.east_mps == pytest.approx(-0.1, abs=0.03)
    # without noise: the vehicle's speed over the pad in the last frame, 0.2 sin(1.9) north
    # and 0.1 east, low-passed over 0.1 s (a lag of ~2 frames of a slow sine)
    obs = VelocityObserver(tau_s=0.1)
    run(obs, 2.0, lambda t: (0.2 * math.sin(t), 0.1), lambda t: (0.15, -0.1))
    assert obs.relative_speed_mps() == pytest.approx(math.hypot(0.2 * math.sin(1.9), 0.1),
                                                     abs=0.005)


def test_a_moving_pad_enters_the_correction_as_feed_forward() -> None:
    """Vehicle still over a pad moving at 0.3 m/s north, perfect estimate: c = +0.3 north."""
    obs = VelocityObserver(tau_s=0.25)
    run(obs, 3.0, lambda t: (0.0, 0.0), lambda t: (0.0, 0.0), pad_v=(0.3, 0.0))
    assert obs.north_mps == pytest.approx(0.3, abs=1e-6)
    assert obs.east_mps == pytest.approx(0.0, abs=1e-9)


def test_bounds_gaps_and_reset() -> None:
    obs = VelocityObserver(tau_s=0.1, max_mps=0.5)
    t_ns = run(obs, 2.0, lambda t: (0.0, 0.0), lambda t: (2.0, -3.0))
    assert (obs.north_mps, obs.east_mps) == (0.5, -0.5)
    # after a gap the next frame is not differenced: a 1 m jump of the offset changes nothing
    before = (obs.north_mps, obs.east_mps)
    obs.gap()
    assert obs.relative_speed_mps() is None
    obs.update(t_ns, (5.0, 5.0), (0.0, 0.0))
    assert (obs.north_mps, obs.east_mps) == before
    # frames further apart than max_gap_s are not differenced either
    obs.update(t_ns + int(0.3e9), (9.0, 9.0), (0.0, 0.0))
    assert (obs.north_mps, obs.east_mps) == before
    obs.reset()
    assert (obs.north_mps, obs.east_mps, obs.relative_speed_mps()) == (0.0, 0.0, None)


def test_body_frame_by_hand() -> None:
    obs = VelocityObserver(north_mps=1.0, east_mps=0.0)
    # facing east (yaw 90 deg): north is to the left
    fwd, right = obs.body_mps(math.pi / 2)
    assert fwd == pytest.approx(0.0, abs=1e-12) and right == pytest.approx(-1.0)
    fwd, right = obs.body_mps(0.0)
    assert (fwd, right) == (1.0, 0.0)
