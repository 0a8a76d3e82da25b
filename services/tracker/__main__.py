"""Tracker shell: observation in, track state out."""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from schemas import Header, Observation, TrackState, TrackStatus, keys
from services.runtime import (
    Bus,
    BusSettings,
    open_session,
    start_service,
)
from services.tracker.settings import TrackerSettings
from services.tracker.track import PadTrack, TrackEstimate, TrackParams

NS_PER_S = 1e9


def params_from(settings: TrackerSettings) -> TrackParams:
    """The core's parameters from the service settings."""
    r_std = np.asarray(settings.r_std)
    return TrackParams(q_accel=np.asarray(settings.q_accel), R=np.diag(r_std**2),
                       P0=np.diag(np.concatenate([r_std, settings.p0_rate_std]) ** 2),
                       tracking_max_age_s=settings.tracking_max_age_s,
                       lost_after_s=settings.lost_after_s, gate_chi2=settings.gate_chi2,
                       reinit_after_rejections=settings.reinit_after_rejections)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: TrackerSettings,
        stop: threading.Event) -> int:
    """Track until stopped."""
    track = PadTrack(params_from(settings))
    with Bus(session, bus_settings, "tracker", stop) as bus:
        bus.subscribe(keys.OBSERVATION, Observation, depth=16)
        states = bus.publisher(keys.TRACK_STATE, TrackState)
        bus.announce()
        while (got := bus.receive()) is not None:
            obs: Observation = got.message
            est = track.step(obs.header.stamp_ns / NS_PER_S, obs.z() if obs.valid else None)
            if est.ignored:  # duplicate or out-of-order stamp: nothing new to say
                bus.counters.count("ignored_out_of_order")
                continue
            if obs.valid and not est.updated:
                bus.counters.count("gated_out")
            if est.reinitialised:
                bus.counters.count("reinitialised")
            states.put(track_state(bus.header(obs.header.stamp_ns, obs.header.source_wall_ns),
                                   obs, est))
    return 0


def track_state(header: Header, obs: Observation, est: TrackEstimate) -> TrackState:
    """The bus message for the estimate after ``obs`` (``header`` stamped like it)."""
    return TrackState(header=header, status=TrackStatus(est.status), x=est.x.tolist(),
                      covariance=est.P.ravel().tolist(), last_valid_age_s=est.last_valid_age_s,
                      image_width_px=obs.image_width_px, image_height_px=obs.image_height_px,
                      intrinsics=obs.intrinsics)


def main() -> int:
    """Entry point of ``python -m services.tracker``."""
    settings, bus_settings, log, stop = start_service("tracker", TrackerSettings)
    with open_session(bus_settings) as session:
        return run(session, bus_settings, settings, stop)


if __name__ == "__main__":
    raise SystemExit(main())
