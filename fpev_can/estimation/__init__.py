"""Estimation: wheel speed and acceleration, driving force and resistance, slip ratio."""
