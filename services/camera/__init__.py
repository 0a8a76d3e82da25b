"""Camera service: publishes frames from a real image source, stamped at capture.

Writes:
    ``padland/<vehicle>/camera/frame`` (:class:`schemas.Frame`), one per captured image, with
    ``header.stamp_ns`` = capture time on the bus clock and ``header.source_wall_ns`` = wall time
    of publication.
    ``padland/<vehicle>/camera/status`` (:class:`schemas.ServiceStatus`).
Reads: nothing from the bus.

Settings (env ``PADLAND_CAMERA_``, YAML section ``camera``), defaults in :mod:`.settings`:
    source: device index (``"0"``), video file, RTSP/GStreamer URL, or a folder of images.
    rate_hz: publication rate; None = the source's own rate (a file's FPS, a device as it
        delivers, 10 Hz for a folder).
    loop: restart a file or folder at its end (default False: the service exits 0 at the end).
    hfov_rad / fx_px, fy_px, cx_px, cy_px: intrinsics (explicit values win over the FOV).
    distortion: the lens's OpenCV coefficients from its calibration, () = none (the detector
    works on the undistorted image; env e.g. ``PADLAND_CAMERA_DISTORTION='[-0.03,0,0,0,0]'``).
    encoding: ``bgr8`` (default) or ``mono8``.

A source that cannot be opened is an error: the service logs why and exits with status 1.
"""
