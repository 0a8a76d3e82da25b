"""Simulator service: synthetic camera, vehicle dynamics and a PX4 stand-in on MAVLink."""
