"""The objectives a lift can minimise, by name: what each one sums, and the configuration fields
(:class:`~jaxlift.problem.ProblemConfig` ``normalize_torques``, ``robot_weight``) that select it.

* ``paper`` — the seed paper's: the human's summed squared joint torques, N·m (∫ Σ τ² dt).
* ``strength`` — the human's torques as fractions of each joint's strength (its torque limit),
  squared and summed: a weak joint's effort counts as much as a strong one's at the same share
  of its strength.
* ``human_robot`` — ``strength`` plus the robot's torques as fractions of its torque limits, with
  the weight :data:`HUMAN_ROBOT_WEIGHT` (the journal follow-up of the paper minimises both
  agents' efforts): the robot no longer lifts for free.  The default (:data:`DEFAULT_OBJECTIVE`).
"""

from __future__ import annotations

import dataclasses

from jaxlift.errors import JaxliftError
from jaxlift.problem import ProblemConfig

HUMAN_ROBOT_WEIGHT = 1.0
"""Weight of the robot's normalised effort in ``human_robot``: 1, a share of the robot's torque
limit counts as much as the same share of a human joint's strength."""


@dataclasses.dataclass(frozen=True)
class Objective:
    """A named objective: the configuration fields that select it, and what it means."""

    name: str
    normalize_torques: bool
    robot_weight: float
    meaning: str

    def applied_to(self, config: ProblemConfig) -> ProblemConfig:
        """``config`` with this objective's fields, every other setting kept."""
        fields = {"normalize_torques": self.normalize_torques, "robot_weight": self.robot_weight}
        return dataclasses.replace(config, **fields)


OBJECTIVES = {
    o.name: o
    for o in (
        Objective("paper", False, 0.0, "the human's summed squared joint torques (the paper's)"),
        Objective("strength", True, 0.0, "the human's torques over its joints' strengths, squared, summed"),
        Objective(
            "human_robot",
            True,
            HUMAN_ROBOT_WEIGHT,
            f"strength's plus {HUMAN_ROBOT_WEIGHT:g} × the robot's torques over its limits, squared",
        ),
    )
}
"""Every named objective, by name, in the order reports show them."""


def objective(name: str) -> Objective:
    """The objective called ``name``; a :class:`~jaxlift.errors.JaxliftError` naming the choices
    for any other."""
    if name not in OBJECTIVES:
        raise JaxliftError(f"unknown objective {name!r}: choose one of {', '.join(OBJECTIVES)}")
    return OBJECTIVES[name]


def objective_of(config: ProblemConfig) -> str | None:
    """The name of ``config``'s objective, or None when its fields select no named one."""
    for o in OBJECTIVES.values():
        if (config.normalize_torques, config.robot_weight) == (o.normalize_torques, o.robot_weight):
            return o.name
    return None


DEFAULT_OBJECTIVE = "human_robot"
"""The objective of :class:`~jaxlift.problem.ProblemConfig`'s defaults: on the paper's task the
only one of the three whose lift is plausible (the human carries the box and neither agent sits
at a torque limit: ``jaxlift paper``'s report, docs/design.md, "Objectives by name"); the paper's
own is ``paper`` (``--objective paper``)."""


def physical_formula(config: ProblemConfig) -> tuple[str, str]:
    """``(formula, unit)`` of ``config``'s objective before scaling (a lift's
    ``objective_physical``): ∫ Σ τ² dt over the human's actuated joints in N²·m²·s, each τ over
    its torque limit (dimensionless; the integral in s) where ``normalize_torques``, plus the
    robot's arm joints times ``robot_weight`` where that is not 0."""
    tau = "(τ/τ_limit)" if config.normalize_torques else "τ"
    unit = "s" if config.normalize_torques else "N²·m²·s"
    if config.robot_weight == 0:
        return f"∫Σ{tau}² dt", unit
    return f"∫(Σ{tau}²_human + {config.robot_weight:g}·Σ{tau}²_robot) dt", unit
