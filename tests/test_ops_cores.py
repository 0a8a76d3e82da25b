"""Pure parts of chaos and soak: the blind-descent finder and the RSS growth, on hand-made data."""

from __future__ import annotations

from schemas import FlightMode, GroundTruth, Header, TrackState, TrackStatus
from services.launcher.chaos import blind_descents
from services.launcher.soak import proc_sample, rss_growth

NS = 1_000_000_000
V = "uav1"


def _truth(t_s: float, vz_mps: float, mode: FlightMode = FlightMode.OFFBOARD) -> GroundTruth:
    return GroundTruth(header=Header(vehicle=V, stamp_ns=int(t_s * NS)),
                       vehicle_position_ned_m=(0.0, 0.0, -3.0),
                       vehicle_velocity_ned_mps=(0.0, 0.0, vz_mps), vehicle_yaw_rad=0.0,
                       height_agl_m=3.0, on_ground=False, armed=True, flight_mode=mode,
                       pad_position_ned_m=(0.0, 0.0, 0.0), pad_yaw_rad=0.0, pad_size_m=1.0,
                       pad_in_view=True)


def _state(t_s: float, status: TrackStatus) -> TrackState:
    return TrackState(header=Header(vehicle=V, stamp_ns=int(t_s * NS)), status=status,
                      x=[0.0] * 10, covariance=[0.0] * 100, image_width_px=640,
                      image_height_px=480)


def test_descending_without_a_recent_tracking_state_is_blind() -> None:
    # Tracking until 2.0 s, coasting after; descending at 0.3 m/s from 0 to 4 s, then holding,
    # then descending again from 5 s. Blind from 3.05 s (> 1 s after the last TRACKING state)
    # until 4 s, and again from 5 s: two episodes. In AUTO.LAND, descending is the autopilot's.
    truth = [_truth(k / 20, 0.3 if k < 80 or k >= 100 else 0.0) for k in range(140)]
    truth += [_truth(7 + k / 20, 0.5, FlightMode.AUTO_LAND) for k in range(20)]
    states = [_state(k / 20, TrackStatus.TRACKING if k <= 40 else TrackStatus.COASTING)
              for k in range(160)]
    assert blind_descents(truth, states) == [3.05, 5.0]
    assert blind_descents(truth, [_state(k / 20, TrackStatus.TRACKING) for k in range(160)]) == []


def test_rss_growth_after_warmup() -> None:
    assert rss_growth([50.0, 100.0, 100.0, 100.0, 110.0]) == 0.10000000000000009
    assert rss_growth([100.0]) is None
    rss_mb, cpu_s = proc_sample(1) or (0.0, 0.0)  # pid 1 always exists
    assert rss_mb >= 0.0 and cpu_s >= 0.0
