"""The named objectives: what each one sums, computed apart from the NLP's own code."""

import dataclasses

import jax
import numpy as np
import pytest

from jaxlift.errors import JaxliftError
from jaxlift.objectives import DEFAULT_OBJECTIVE, OBJECTIVES, objective, objective_of, physical_formula
from jaxlift.problem import LiftProblem, ProblemConfig, make_params
from jaxlift.task import paper_task

SMALL = ProblemConfig(n_ctrl=6, n_time=5)


def test_names_and_fields():
    assert list(OBJECTIVES) == ["paper", "strength", "human_robot"]
    assert objective_of(ProblemConfig()) == DEFAULT_OBJECTIVE
    for name, o in OBJECTIVES.items():
        config = o.applied_to(SMALL)
        assert objective_of(config) == name and (config.n_ctrl, config.n_time) == (6, 5)
    assert objective_of(dataclasses.replace(SMALL, robot_weight=0.37)) is None
    choices = "paper, strength, human_robot"
    with pytest.raises(JaxliftError, match=f"unknown objective 'effort': choose one of {choices}"):
        objective("effort")


def test_each_objective_names_its_unscaled_formula_and_unit():
    """What `jaxlift solve` prints beside objective_physical: N²·m²·s for torques, s for torques
    over their limits, the robot's term only where it is weighted."""
    assert physical_formula(OBJECTIVES["paper"].applied_to(SMALL)) == ("∫Στ² dt", "N²·m²·s")
    assert physical_formula(OBJECTIVES["strength"].applied_to(SMALL)) == ("∫Σ(τ/τ_limit)² dt", "s")
    formula, unit = physical_formula(OBJECTIVES["human_robot"].applied_to(SMALL))
    assert formula == "∫(Σ(τ/τ_limit)²_human + 1·Σ(τ/τ_limit)²_robot) dt" and unit == "s"
    weighted = dataclasses.replace(OBJECTIVES["paper"].applied_to(SMALL), robot_weight=0.5)
    assert physical_formula(weighted) == ("∫(Στ²_human + 0.5·Στ²_robot) dt", "N²·m²·s")
    from jaxlift.sensitivity import quantity_names  # the sensitivities' unit of objective_physical too

    params = make_params(paper_task())
    for name, unit in (("paper", "N²·m²·s"), ("human_robot", "s")):
        names, units = quantity_names(params, OBJECTIVES[name].applied_to(SMALL))
        assert units[names.index("objective_physical")] == unit


@pytest.mark.parametrize("name", list(OBJECTIVES))
def test_each_objective_sums_what_it_says(name):
    """At a fixed x, the NLP's objective (physical and scaled) equals the trapezoidal sum of the
    torques as the objective names them: the human's actuated joints (over their strengths when
    normalised) and the robot's arm (over its limits) times the weight."""
    o = OBJECTIVES[name]
    problem = LiftProblem(o.applied_to(SMALL))
    params = make_params(paper_task())
    x = jax.jit(problem.initial_guess)(params)
    x = x + 0.01 * np.random.default_rng(0).normal(size=x.shape)  # torques of a moving lift
    ev = jax.jit(problem.evaluate)(x, params)
    human, robot = params.human, params.robot
    h_limit = np.maximum(np.abs(human.tau_min), np.abs(human.tau_max))[human.actuated]
    r_limit = np.asarray(robot.tau_max)[robot.actuated]
    tau_h = np.asarray(ev.human_tau)[:, human.actuated] / (h_limit if o.normalize_torques else 1.0)
    tau_r = np.asarray(ev.robot_tau)[:, robot.actuated] / (r_limit if o.normalize_torques else 1.0)
    integrand = (tau_h**2).sum(1) + o.robot_weight * (tau_r**2).sum(1)
    T = paper_task().duration
    h = T / (SMALL.n_time - 1)
    expected = h * (integrand.sum() - 0.5 * (integrand[0] + integrand[-1]))  # the trapezoidal rule
    assert float(ev.objective_physical) == pytest.approx(expected, rel=1e-12)
    # scaled by the objective of torques at half of each limit held for T
    h_half = 0.5 * h_limit / (h_limit if o.normalize_torques else 1.0)
    r_half = 0.5 * r_limit / (r_limit if o.normalize_torques else 1.0)
    reference = T * ((h_half**2).sum() + o.robot_weight * (r_half**2).sum())
    assert float(ev.objective) == pytest.approx(expected / reference, rel=1e-12)
    if name == "human_robot":  # the robot's effort counts: more than the strength objective alone
        alone = jax.jit(LiftProblem(OBJECTIVES["strength"].applied_to(SMALL)).evaluate)(x, params)
        assert float(ev.objective_physical) > float(alone.objective_physical) > 0
