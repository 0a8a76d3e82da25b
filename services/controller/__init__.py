"""Controller service: IBVS landing (the paper's eqs. 13-15, Algorithm 2) in a state machine.

Reads:
    ``padland/<vehicle>/tracker/state`` (:class:`schemas.TrackState`, with the frame's
    intrinsics), FIFO of 16.
    ``padland/<vehicle>/gateway/telemetry`` (:class:`schemas.Telemetry`: height, attitude for
    tilt compensation, position, rangefinder), newest only; every one is also kept in a short
    attitude history.
Writes:
    ``padland/<vehicle>/controller/setpoint`` (:class:`schemas.Setpoint`), exactly one per
    received track state, carrying that state's ``stamp_ns`` and ``source_wall_ns`` unchanged,
    and the landing ``phase``, ``phase_reason``, ``height_m``, ``height_source``, ``retries``.
    ``padland/<vehicle>/controller/status`` (:class:`schemas.ServiceStatus`), detail counters
    per mode (``mode_track`` ...), ``phase``, ``retries``, ``inputs_clamped``.

Settings (env ``PADLAND_CONTROLLER_``, YAML section ``controller``; see :mod:`.settings`):
    preset "pid" (one of original, p, pd, pid; :mod:`.presets` says what each is),
    xy_kp/xy_ki/xy_kd/xy_tau_d_s, yaw_kp/yaw_ki/yaw_kd/yaw_tau_d_s, height_scaled_gains,
    max_xy_speed_mps, max_yaw_rate_radps, descent_step_m (Z_f), descent_gain_per_s (k_z),
    square_tol_px, land_height_m: None (= preset's); reference_height_m 4.0,
    max_descent_mps 0.5, final_descent_mps 0.2, max_climb_mps 0.5, descend_max_error_px 60.0,
    descend_max_heading_error_rad 0.15, reapproach_after_s 0.5, final_height_m 1.0,
    land_max_error_px 20.0, land_max_heading_error_rad 0.05, state_timeout_s 0.5,
    telemetry_timeout_s 0.5,
    image_x_axis "right", image_y_axis "back", tilt_compensation True, attitude_history_s 1.0,
    use_rangefinder True, use_pad_size True, pad_size_m 1.0, target_timeout_s 1.5 (PLD_BTOUT),
    search_height_m 10 (PLD_SRCH_ALT), search_min_climb_m 0.5, search_timeout_s 10 (PLD_SRCH_TOUT),
    climb_on_start True, max_retries 3 (PLD_MAX_SRCH, PLND_RET_MAX), final_action "land"
    (land/hold/rtl; PLND_STRICT), final_approach_height_m 0.0 (PLD_FAPPR_ALT).

Behaviour: the phases and laws are in :mod:`.landing`. Active only while the telemetry's
phase is ``offboard``; a descent is commanded only while the track is ``tracking``; LAND (the
gateway's MAV_CMD_NAV_LAND) when Algorithm 2's landing condition holds at the measured
land_height_m (the paper's 0.2 m by default), or as the final action.

Core: :mod:`.pid` (:class:`~.pid.Pid`), :mod:`.presets` (:data:`~.presets.PRESETS`),
:mod:`.tilt` (tilt compensation, attitude history) and :mod:`.landing`
(:class:`~.landing.LandingController`).
"""
