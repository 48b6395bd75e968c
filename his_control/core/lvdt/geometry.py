"""Where the two LVDTs sit: roll angle <-> vertical displacements at the sensors.

Frame convention (REP 103): x forward, y left, z up; a positive roll lifts the left side.
The sensors sit at +/- ``lever_arm_m`` (half the track) from the roll centre, so
``z_left = a sin(phi)``, ``z_right = -a sin(phi)`` and ``phi = asin((z_left - z_right) / 2a)``.
"""
from __future__ import annotations

import math

from his_control.core.errors import SampleError


def displacements(roll_rad: float, lever_arm_m: float) -> tuple[float, float]:
    """Vertical displacement (m) of the frame at the left and right sensor for a roll angle."""
    z = lever_arm_m * math.sin(roll_rad)
    return z, -z


def roll_from_displacements(z_left_m: float, z_right_m: float, lever_arm_m: float) -> float:
    """Roll angle (rad) from the two vertical displacements; SampleError if impossible."""
    if not (math.isfinite(z_left_m) and math.isfinite(z_right_m)):
        raise SampleError(f'non-finite displacement (left {z_left_m}, right {z_right_m})')
    ratio = (z_left_m - z_right_m) / (2.0 * lever_arm_m)
    if abs(ratio) > 1.0:
        raise SampleError(f'displacement difference {z_left_m - z_right_m:.4g} m exceeds the '
                          f'sensor spacing {2.0 * lever_arm_m:.4g} m')
    return math.asin(ratio)
