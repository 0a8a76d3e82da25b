"""Tracker service: Kalman estimate of the landing pad from the detector's observations."""
