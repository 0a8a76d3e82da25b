"""Tracker service: the paper's 10-state Kalman filter on the pad in image space (eqs. 3-12).

Reads:
    ``padland/<vehicle>/detector/observation`` (:class:`schemas.Observation`), FIFO of 16.
Writes:
    ``padland/<vehicle>/tracker/state`` (:class:`schemas.TrackState`), one per observation,
    predicted every frame and corrected on valid observations, with the observation's stamps.
    ``padland/<vehicle>/tracker/status`` (:class:`schemas.ServiceStatus`).

Settings (env ``PADLAND_TRACKER_``, YAML section ``tracker``; defaults in :mod:`.settings`):
    q_diag 1e-4 x10, r_diag (1e-4, 1e-4, 1e-2, 1e-2, 1e-2), p0_diag (2, 2, 5, 5, 5.625,
    1e-3 x5), tracking_max_age_s 0.25, lost_after_s 1.0, gate_mahalanobis None (off).

Core: :mod:`.kalman` (predict/update) and :mod:`.track` (:class:`~.track.PadTrack`).
"""
