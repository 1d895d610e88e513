"""Lifting tasks: what is given to the optimiser (seed §3: box, its start and goal, the duration,
who lifts and where they stand).

World frame: x forward from the human toward the robot, y to the human's left, z up, the floor at
z = 0 (see :mod:`jaxlift.models.placement`).  The human faces +x, the robot faces −x.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from jaxlift.arrays import namespace
from jaxlift.errors import JaxliftError
from jaxlift.files import read_structured
from jaxlift.models.human import HEIGHT_RANGE, MASS_RANGE, SEXES

PAPER_STANDING_DISTANCE = 1.3
"""Seed Table 4: distance between the human's feet and the robot's base, m."""


@dataclasses.dataclass(frozen=True)
class LiftTask:
    """One collaborative lift.  All positions in the world frame, metres.

    Attributes:
        box_mass: kg.
        box_size: (width along y, depth along x, height along z), m.
        box_start, box_goal: the box centre at t = 0 and t = T (the box is level at both).
        duration: T, s.
        human_height, human_mass, human_sex: stature (m), body mass (kg), "male" / "female".
        human_position: the floor point below the human's hip centre (between the feet).
        robot_position: the floor point below the robot's ``right_arm_base_link``.
        robot_base_height: height of ``right_arm_base_link`` above the floor (its pedestal), m.
    """

    box_mass: float = 10.0
    box_size: tuple[float, float, float] = (0.40, 0.25, 0.20)
    box_start: tuple[float, float, float] = (0.5, -0.23, 0.2)
    box_goal: tuple[float, float, float] = (0.425, -0.23, 0.7)
    duration: float = 1.2
    human_height: float = 1.75
    human_mass: float = 75.0
    human_sex: str = "male"
    human_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    robot_position: tuple[float, float, float] = (PAPER_STANDING_DISTANCE, -0.23, 0.0)
    robot_base_height: float = 0.5

    def __post_init__(self):
        for name in ("box_size", "box_start", "box_goal", "human_position", "robot_position"):
            value = getattr(self, name)
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise JaxliftError(f"{name} must be three numbers, got {value!r}") from None
            if arr.shape != (3,) or not np.isfinite(arr).all():
                raise JaxliftError(f"{name} must be three finite numbers, got {value!r}")
            object.__setattr__(self, name, tuple(float(v) for v in arr))
        for name in ("box_mass", "duration", "human_height", "human_mass", "robot_base_height"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise JaxliftError(f"{name} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise JaxliftError(f"{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.box_mass <= 0:
            raise JaxliftError(f"box_mass must be positive, got {self.box_mass} kg")
        if self.box_mass > 60:
            raise JaxliftError(f"box_mass {self.box_mass} kg is beyond what the pair can lift (max 60)")
        if min(self.box_size) <= 0:
            raise JaxliftError(f"box_size must be positive lengths, got {self.box_size}")
        if self.duration <= 0:
            raise JaxliftError(f"duration T must be positive, got {self.duration} s")
        if not HEIGHT_RANGE[0] <= self.human_height <= HEIGHT_RANGE[1]:
            raise JaxliftError(f"human_height must be within {HEIGHT_RANGE} m, got {self.human_height}")
        if not MASS_RANGE[0] <= self.human_mass <= MASS_RANGE[1]:
            raise JaxliftError(f"human_mass must be within {MASS_RANGE} kg, got {self.human_mass}")
        if self.human_sex not in SEXES:
            raise JaxliftError(f"human_sex must be one of {SEXES}, got {self.human_sex!r}")
        if not 0.0 <= self.robot_base_height <= 1.5:
            raise JaxliftError(f"robot_base_height must be within [0, 1.5] m, got {self.robot_base_height}")
        half_height = self.box_size[2] / 2
        for name in ("box_start", "box_goal"):
            if getattr(self, name)[2] < half_height:
                raise JaxliftError(f"{name} puts the box below the floor (centre z < height / 2)")
        self._check_reach()

    def _check_reach(self) -> None:
        """Refuse box locations that no posture reaches (a coarse, conservative bound)."""
        width, depth, height = self.box_size
        arm = (0.1618 + 0.1545 + 0.0495) * self.human_height
        hip = 0.530 * self.human_height
        trunk = 0.2961 * self.human_height
        shoulder_half = 0.1295 * self.human_height
        for name in ("box_start", "box_goal"):
            centre = np.asarray(getattr(self, name))
            hand = centre + np.array([-depth / 2, 0.0, -height / 2])
            flange = centre + np.array([depth / 2, 0.0, -height / 2])
            # the shoulder lies within trunk + shoulder_half of the (possibly sunk) hip
            hip_point = np.array([self.human_position[0], self.human_position[1], hip])
            lowest_hip = hip_point - np.array([0, 0, 0.4])
            reach = arm + trunk + shoulder_half
            if min(np.linalg.norm(hand - hip_point), np.linalg.norm(hand - lowest_hip)) > reach:
                raise JaxliftError(f"{name} {tuple(getattr(self, name))} is out of the human's reach")
            j1 = np.array([self.robot_position[0], self.robot_position[1], self.robot_base_height + 0.317])
            if np.linalg.norm(flange - j1) > 1.25:
                raise JaxliftError(f"{name} {tuple(getattr(self, name))} is out of the robot's reach")
            if hand[0] <= self.human_position[0] + 0.1:
                raise JaxliftError(f"{name} puts the box behind the human's toes")

    @property
    def human_grasp(self) -> np.ndarray:
        """Where the hand holds the box, in box coordinates: the middle of the bottom edge nearest
        the human (3,), m."""
        return grasp_points(self.box_size)[0]

    @property
    def robot_grasp(self) -> np.ndarray:
        """Where the flange holds the box, in box coordinates: the middle of the far bottom edge."""
        return grasp_points(self.box_size)[1]

    def replace(self, **changes) -> LiftTask:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def grasp_points(box_size) -> tuple:
    """The hand's and the flange's grasp points in box coordinates, (3,) each, m: the middle of
    the bottom edge nearest the human and of the far one, for ``box_size`` = (width, depth,
    height) — numbers, or JAX tracers (:mod:`jaxlift.arrays`)."""
    xp = namespace(box_size)
    width, depth, height = box_size
    zero = 0.0 * depth
    return xp.stack([-depth / 2, zero, -height / 2]), xp.stack([depth / 2, zero, -height / 2])


def paper_task() -> LiftTask:
    """The seed paper's Table 4 task in explicit world coordinates (floor z = 0).

    Table 4 gives: feet 0.375, initial hand / EE 0.1, robot base 0.675, final hand / EE vertical
    0.6 and horizontal 0.3, standing distance L = 1.3, T = 1.2 s, box 10 kg.  We read it as:

    * the human's feet at x = 0 and the robot's base at x = L = 1.3 m;
    * 0.375 m from the feet to the hand's grasp point (the box's near bottom edge) and 0.675 m from
      the robot's base to the flange's (the far bottom edge): the box is 1.3 − 0.375 − 0.675 =
      0.25 m deep;
    * the grasp points start 0.1 m above the floor and end 0.6 m above it, the hand 0.3 m in front
      of the feet (the box ends 0.075 m nearer the human, the asymmetry the paper remarks on);
    * the box is 0.40 m wide and 0.20 m high (not given in the paper), so its centre goes from
      (0.5, y, 0.2) to (0.425, y, 0.7);
    * box and robot stand in line with the human's right shoulder, y = −0.23 m (the paper's model
      is planar in effect), and the robot's ``right_arm_base_link`` is 0.5 m above the floor (the
      paper gives no pedestal height; 0.5 m keeps both grasp heights within the arm's reach).
    """
    return LiftTask()


# --------------------------------------------------------------------------------------------
# Grids
# --------------------------------------------------------------------------------------------

VECTOR_FIELDS = ("box_size", "box_start", "box_goal", "human_position", "robot_position")
SCALAR_FIELDS = ("box_mass", "duration", "human_height", "human_mass", "robot_base_height")


def paper_variants() -> list[LiftTask]:
    """The paper's task and 7 variants of it: box mass 5-15 kg, goal moved by up to 4 cm in x
    and 8 cm in z — the varied tasks the solver tests and studies compare with IPOPT on."""
    p = paper_task()
    variants = ((5, 0, 0), (15, 0, 0), (8, -0.03, 0.05), (12, 0.03, -0.05))
    variants += ((6, 0.02, 0.08), (14, -0.02, 0.03), (10, 0.04, 0.06))
    x, y, z = p.box_goal
    return [p] + [p.replace(box_mass=float(m), box_goal=(x + dx, y, z + dz)) for m, dx, dz in variants]


def task_grid(base: LiftTask | None = None, **axes) -> list[LiftTask]:
    """The Cartesian product of ``axes`` over ``base`` (default :func:`paper_task`).

    Each axis maps a :class:`LiftTask` field to a list of values, e.g.
    ``task_grid(box_mass=[5, 10, 15], box_goal=[(0.42, -0.23, 0.6), (0.42, -0.23, 0.8)])``.
    """
    base = base or paper_task()
    fields = {f.name for f in dataclasses.fields(LiftTask)}
    for name, values in axes.items():
        if name not in fields:
            raise JaxliftError(f"unknown task parameter {name!r}; known: {', '.join(sorted(fields))}")
        if not isinstance(values, (list, tuple)) or len(values) == 0:
            raise JaxliftError(f"grid axis {name!r} must be a non-empty list")
    names = list(axes)
    return [base.replace(**dict(zip(names, combo, strict=True)))
            for combo in itertools.product(*(axes[n] for n in names))]


def load_task(path: str | Path) -> LiftTask:
    """A task from a TOML file whose keys are :class:`LiftTask` fields (missing = paper task)."""
    data = read_structured(path, "task file", "TOML")
    fields = {f.name for f in dataclasses.fields(LiftTask)}
    unknown = set(data) - fields
    if unknown:
        raise JaxliftError(f"task file {path}: unknown keys {', '.join(sorted(unknown))}")
    return paper_task().replace(**data)
