"""Tracker service: the paper's 10-state Kalman filter on the pad in image space (eqs. 3-12).

Reads:
    ``padland/<vehicle>/detector/observation`` (:class:`schemas.Observation`), FIFO of 16.
Writes:
    ``padland/<vehicle>/tracker/state`` (:class:`schemas.TrackState`), one per observation,
    predicted every frame and corrected on valid observations, with the observation's stamps.
    ``padland/<vehicle>/tracker/status`` (:class:`schemas.ServiceStatus`).

Settings (env ``PADLAND_TRACKER_``, YAML section ``tracker``; defaults in :mod:`.settings`):
    r_std, q_accel, p0_rate_std (measured, see :mod:`.track`), tracking_max_age_s 0.25,
    lost_after_s 1.0, gate_chi2 20.515 (chi-square 5 dof, 0.999), reinit_after_rejections 5.
    The published covariance is P in the state's units [px^2, rad^2, (px/s)^2, (rad/s)^2].
    Status counters: ``gated_out``, ``reinitialised``, ``ignored_out_of_order``.

Core: :mod:`.kalman` (predict/update) and :mod:`.track` (:class:`~.track.PadTrack`).
"""
