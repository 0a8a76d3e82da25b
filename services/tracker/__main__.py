"""Tracker shell: observation in, track state out."""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from schemas import Observation, TrackState, TrackStatus, keys
from services.runtime import (
    Bus,
    BusSettings,
    start_service,
    zenoh_config,
)
from services.tracker.settings import TrackerSettings
from services.tracker.track import PadTrack, TrackParams

NS_PER_S = 1e9


def params_from(settings: TrackerSettings) -> TrackParams:
    """The core's parameters from the service settings."""
    return TrackParams(Q=np.diag(settings.q_diag), R=np.diag(settings.r_diag),
                       P0=np.diag(settings.p0_diag),
                       tracking_max_age_s=settings.tracking_max_age_s,
                       lost_after_s=settings.lost_after_s,
                       gate_mahalanobis=settings.gate_mahalanobis)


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
            states.put(TrackState(
                header=bus.header(obs.header.stamp_ns, obs.header.source_wall_ns),
                status=TrackStatus(est.status), x=est.x.tolist(),
                covariance=est.P.ravel().tolist(), last_valid_age_s=est.last_valid_age_s,
                image_width_px=obs.image_width_px, image_height_px=obs.image_height_px))
    return 0


def main() -> int:
    """Entry point of ``python -m services.tracker``."""
    settings, bus_settings, log, stop = start_service("tracker", TrackerSettings)
    with zenoh.open(zenoh_config(bus_settings)) as session:
        return run(session, bus_settings, settings, stop)


if __name__ == "__main__":
    raise SystemExit(main())
