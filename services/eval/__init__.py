"""Offline evaluations and benchmarks (``padland eval ...``, ``padland bench``).

They run the services' own cores in-process on the sim, with ground truth from the world (the
projection of the pad's known corners through the known camera pose), never from the code
being measured.
"""
