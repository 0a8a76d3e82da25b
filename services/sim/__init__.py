"""Sim service: synthetic downward camera, vehicle dynamics and a PX4 SITL stand-in on MAVLink.

It replaces both the camera and PX4: it publishes frames on the camera's key and answers the
gateway on MAVLink (UDP) the way PX4 SITL does, so the gateway cannot tell it from PX4.

Reads: MAVLink from the gateway on ``mavlink_connection`` (no Zenoh input). Writes, per camera
period of sim time t_k, in this order: ``padland/<v>/sim/clock`` (Clock, stamp t_k),
``padland/<v>/camera/frame`` (Frame, stamp t_k, source_wall_ns = wall time),
``padland/<v>/sim/ground_truth`` (GroundTruth, same stamps); status on ``padland/<v>/sim/status``
with detail counters frames, lockstep_timeouts, lockstep_engaged, lockstep_waiting_ms,
mavlink_in/out/bad, setpoints_valid/dropped, commands, flight_mode. Settings: ``SimSettings``.

Lockstep: after frame k the sim serves MAVLink until a SET_POSITION_TARGET_LOCAL_NED with
``time_boot_ms == t_k [ms] % 2**32`` arrives (or ``lockstep_timeout_s`` of wall time passes). It
engages with the first setpoint ever received; before that the sim runs in real time, so a
gateway started late still sees 1 Hz heartbeats and HOME_POSITION at their real rates.

Settings (env ``PADLAND_SIM_``, YAML section ``sim``): see :mod:`.settings` (seed 1, pad_path
None = the project's pad, pad_size_m 1.0, camera 640x480 with hfov 2.0 rad at 20 Hz, mounting
right/back, lockstep True, mavlink_connection ``udpout:127.0.0.1:14540``, PX4 parameters).

Core: :mod:`.camera_model`, :mod:`.dynamics`, :mod:`.px4`, :mod:`.world`; I/O: :mod:`.mavlink_link`.
"""
