"""Sim service: synthetic downward camera, vehicle dynamics and a PX4 SITL stand-in on MAVLink.

It replaces both the camera and PX4: it publishes frames on the camera's key and answers the
gateway on MAVLink (UDP) the way PX4 SITL does, so the gateway cannot tell it from PX4.

Reads: MAVLink from the gateway on ``mavlink_connection`` (no Zenoh input). Writes, per camera
period of sim time t_k, in this order: ``padland/<v>/sim/clock`` (Clock, stamp t_k),
``padland/<v>/camera/frame`` (Frame, stamp t_k + the camera's stamp error, source_wall_ns =
wall time; not for a dropped frame), ``padland/<v>/sim/ground_truth`` (GroundTruth, the frame's
stamps); status on ``padland/<v>/sim/status`` with detail counters frames, frames_dropped,
lockstep_timeouts, lockstep_engaged, lockstep_waiting_ms, mavlink_in/out/bad,
setpoints_valid/dropped, commands, flight_mode. Settings: ``SimSettings``.

Lockstep: after frame k the sim serves MAVLink until a SET_POSITION_TARGET_LOCAL_NED with
``time_boot_ms == t_k [ms] % 2**32`` arrives (or ``lockstep_timeout_s`` of wall time passes). It
engages with the first setpoint ever received; before that the sim runs in real time, so a
gateway started late still sees 1 Hz heartbeats and HOME_POSITION at their real rates.

The world comes from a scenario (:mod:`.scenario`): ``PADLAND_SIM_SCENARIO`` names one of
``ideal`` (the sim before scenarios: nadir gimbal camera, no latency, perfect telemetry, no
wind or camera effects), ``default`` (realistic: body-fixed tilting camera with lens
distortion, 100 ms control latency, Dryden wind, sensor noise, motion blur, drops and stamp
jitter, an EKF-like estimate, a rangefinder), ``windy``, ``low-light``, ``occluded``,
``moving``, ``far-start``, ``elevated-pad``; ``PADLAND_SIM_SCENARIO_OVERRIDES`` (JSON) changes
single fields, e.g. ``{"wind.mean_mps": 5}``. A dropped frame is not published (its truth is);
in lockstep the sim does not wait for an answer to it. Frames carry the camera's stamp (capture
time + jitter) and the lens distortion in their intrinsics; the lockstep handshake matches that
stamp.

Settings (env ``PADLAND_SIM_``, YAML section ``sim``): see :mod:`.settings` (seed 1, pad_path
None = the project's pad, scenario ``ideal``, lockstep True, mavlink_connection
``udpout:127.0.0.1:14540``, PX4 parameters).

Core: :mod:`.scenario` (config and :func:`.scenario.build_world`), :mod:`.world`,
:mod:`.dynamics`, :mod:`.wind`, :mod:`.sensors`, :mod:`.camera_model`, :mod:`.camera_effects`,
:mod:`.px4`; I/O: :mod:`.mavlink_link`.
"""
