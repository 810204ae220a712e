"""Calibrated photos of a bent tube to a sub-pixel centerline, slope angle, deflection and M = phi/s."""
