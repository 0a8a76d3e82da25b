"""Detector service: finds the landing pad in camera frames and publishes observations."""
