"""Controller service: the paper's IBVS landing controller (eqs. 13-15, Algorithm 2).

Reads:
    ``padland/<vehicle>/tracker/state`` (:class:`schemas.TrackState`), FIFO of 16.
    ``padland/<vehicle>/gateway/telemetry`` (:class:`schemas.Telemetry`), newest only.
Writes:
    ``padland/<vehicle>/controller/setpoint`` (:class:`schemas.Setpoint`), exactly one per
    received track state, carrying that state's ``stamp_ns`` and ``source_wall_ns`` unchanged.
    ``padland/<vehicle>/controller/status`` (:class:`schemas.ServiceStatus`), detail counters
    per mode (``mode_track`` ...).

Settings (env ``PADLAND_CONTROLLER_``, YAML section ``controller``; see :mod:`.settings`):
    preset "pd" (one of p, pd, pid), xy_kp/xy_ki/xy_kd/xy_tau_d_s and yaw_kp/yaw_ki/yaw_kd/
    yaw_tau_d_s None (= preset's), height_scaled_gains True, reference_height_m 4.0,
    max_xy_speed_mps 1.0, max_yaw_rate_radps 0.5, max_descent_mps 0.5, descent_step_m 0.3 (Z_f),
    descent_gain_per_s 1.0 (k_z), square_tol_px 5.0, descend_max_error_px 60.0,
    land_height_m 0.6, land_max_error_px 20.0, land_max_heading_error_rad 0.05,
    state_timeout_s 0.5, telemetry_timeout_s 0.5,
    image_x_axis "right", image_y_axis "back".

Behaviour: active only while the telemetry's phase is ``offboard``; HOLD on a lost/stale track
or stale telemetry; LAND (latched) when Algorithm 2's landing condition holds, which the gateway
turns into MAV_CMD_NAV_LAND. While descending u_z = Z_p - Z_f, so the hand-over happens at a
measured height of land_height_m + descent_step_m (0.9 m by default).

Core: :mod:`.pid` (:class:`~.pid.Pid`, :data:`~.pid.PRESETS`) and :mod:`.landing`
(:class:`~.landing.LandingController`).
"""
