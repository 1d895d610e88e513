"""Where chains stand in the world.

World frame: **x forward** (from the human toward the robot), **y to the human's left**, **z up**;
gravity ``(0, 0, -9.81)``.  The seed paper's DH tables start in a y-up frame (its Table 1 row 3
carries the hip height along the third translation); :data:`PAPER_TO_WORLD` turns that frame into
ours (paper x → world y, paper y → world z, paper z → world x), so the paper's first three DH rows
translate along world x, y and z.
"""

from __future__ import annotations

import numpy as np

from jaxlift.arrays import is_traced, namespace, with_entry
from jaxlift.errors import JaxliftError

PAPER_TO_WORLD = np.array([
    [0.0, 0.0, 1.0, 0.0],
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
])
"""4x4 rotation from the paper's y-up DH frame 0 to the z-up world."""


def rot_z(angle: float) -> np.ndarray:
    """4x4 rotation about the world z axis by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def placement(position=(0.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    """Base (4x4) of a chain whose DH frame 0 is the paper's, standing at ``position`` (m, world)
    and turned by ``yaw`` (rad) about world z: yaw 0 faces +x, yaw π faces −x.  ``position`` may
    hold JAX tracers (then so does the base; :mod:`jaxlift.arrays`)."""
    position = namespace(position).asarray(position, dtype=float)
    if position.shape != (3,) or not (is_traced(position) or np.isfinite(position).all()):
        raise JaxliftError(f"position must be three finite numbers (m), got {position.tolist()}")
    if not np.isfinite(yaw):
        raise JaxliftError(f"yaw must be finite, got {yaw}")
    T = rot_z(float(yaw)) @ PAPER_TO_WORLD
    return with_entry(T, (slice(0, 3), 3), position)
