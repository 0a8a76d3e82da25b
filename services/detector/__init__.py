"""Detector service: finds the landing pad in camera frames (paper III-A/B, eqs. 1-2).

Reads:
    ``padland/<vehicle>/camera/frame`` (:class:`schemas.Frame`), newest only: a slow detector
    drops frames, it never falls behind.
    ``padland/<vehicle>/tracker/state`` (:class:`schemas.TrackState`), newest only: when
    tracking and at most ``prior_max_age_s`` from the frame, moved to the frame's stamp at its
    rates, it is the backend's prior (where to look).
    ``padland/<vehicle>/gateway/telemetry`` (:class:`schemas.Telemetry`), newest only: when
    fresh, its height bounds the pad's apparent size (``pad_size_m``, ``side_band``).
Writes:
    ``padland/<vehicle>/detector/observation`` (:class:`schemas.Observation`), one for every
    frame it processes, valid or not, with the frame's ``stamp_ns`` and ``source_wall_ns``.
    ``padland/<vehicle>/detector/status`` (:class:`schemas.ServiceStatus`).

Settings (env ``PADLAND_DETECTOR_``, YAML section ``detector``; defaults in :mod:`.settings`):
    template_path (default: the project's pad), backend ``auto`` | ``feature`` | ``direct`` |
    ``global`` | ``fiducial`` (default auto, see :mod:`.backends`), and for the feature backend
    method ``sift`` | ``orb`` (default sift), norm ``l2`` | ``l1``, matcher ``bf`` | ``flann``,
    ratio 0.75, min_matches 8, min_inliers 8, ransac_reproj_px 4.0, max_features 0
    (= unlimited for SIFT), sift_contrast_threshold 0.08, robust_method magsac | ransac,
    min_area_frac 0.0005, max_area_frac 16, max_aspect 3, min_interior_angle_deg 50,
    template_max_side_px 640; region of interest roi_margin_frac 0.6, track_pad_px 120; ECC
    direct_min_correlation 0.8, global_min_correlation 0.8; fiducial_dictionary
    DICT_APRILTAG_36h11, fiducial_ids () (= every marker in the template); prior_max_age_s 0.5.

A frame whose intrinsics carry lens distortion is detected on its undistorted (pinhole) image
and answered in the frame's own pixels (:mod:`.lens`).

Core: :mod:`.features` (matching), :mod:`.geometry` (eq. 2 and the observation Z),
:mod:`.detector` (:class:`~.detector.PadDetector`), :mod:`.backends` (the backends,
:func:`~.backends.make_backend`), :mod:`.lens` (the frame's lens).
"""
