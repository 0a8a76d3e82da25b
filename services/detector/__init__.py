"""Detector service: finds the landing pad in camera frames (paper III-A/B, eqs. 1-2).

Reads:
    ``padland/<vehicle>/camera/frame`` (:class:`schemas.Frame`), newest only: a slow detector
    drops frames, it never falls behind.
Writes:
    ``padland/<vehicle>/detector/observation`` (:class:`schemas.Observation`), one for every
    frame it processes, valid or not, with the frame's ``stamp_ns`` and ``source_wall_ns``.
    ``padland/<vehicle>/detector/status`` (:class:`schemas.ServiceStatus`).

Settings (env ``PADLAND_DETECTOR_``, YAML section ``detector``; defaults in :mod:`.settings`):
    template_path (default: the project's pad), method ``sift`` | ``orb`` (default sift),
    ratio 0.75, min_matches 8, min_inliers 8, ransac_reproj_px 4.0, max_features 0
    (= unlimited for SIFT), sift_contrast_threshold 0.08, robust_method magsac | ransac,
    min_area_frac 0.0005, max_area_frac 16, max_aspect 3.

Core: :mod:`.features` (matching), :mod:`.geometry` (eq. 2 and the observation Z),
:mod:`.detector` (:class:`~.detector.PadDetector`).
"""
