"""The geometry of a tendon across one hinge of the twin's chain, for the statics tests.

The twin puts each hinge at the middle of a segment and the spacer holes at the segment
ends, so a tendon's chord across a hinge runs between two holes half a segment above and
below it. Planar, in the x-z plane: z up, the backbone hanging along -z, a turn toward +x
positive.
"""

from __future__ import annotations

import math

import numpy as np


def _lower_hole(offset_m: float, turn: float, half_m: float) -> np.ndarray:
    """The hole below the hinge, on the body turned by ``turn``: ``offset_m`` along its x axis
    (cos, sin) and ``half_m`` down its axis (sin, -cos)."""
    return offset_m * np.array([math.cos(turn), math.sin(turn)]) + half_m * np.array(
        [math.sin(turn), -math.cos(turn)]
    )


def chord(offset_m: float, turn: float, half_m: float) -> float:
    """Length of a tendon's chord across one of the twin's hinges (m): its holes sit on the
    spacers ``half_m`` above and below the hinge (at the middle of a segment), ``offset_m``
    off the axis toward +x (signed), and the hinge turns by ``turn`` toward +x."""
    return float(np.linalg.norm(np.array([offset_m, half_m]) - _lower_hole(offset_m, turn, half_m)))


def moment_arm(offset_m: float, turn: float, half_m: float) -> float:
    """-d chord / d turn (m): the tension's moment about the hinge per newton. For small turns
    offset + half·turn/2: the hinge, kinked away from the straight chord, sits further from it."""
    upper, lower = np.array([offset_m, half_m]), _lower_hole(offset_m, turn, half_m)
    d_lower = offset_m * np.array([-math.sin(turn), math.cos(turn)]) + half_m * np.array(
        [math.cos(turn), math.sin(turn)]
    )
    return float((upper - lower) @ d_lower / np.linalg.norm(upper - lower))
