"""The varied tasks the solver tests share (and experiments/study_restarts.py solves)."""

import numpy as np

from jaxlift.task import paper_task


def varied_tasks():
    """The paper's task and 7 variants: box mass 5-15 kg, goal moved up to 4 cm in x and 8 cm in
    z."""
    p = paper_task()
    variants = ((5, 0, 0), (15, 0, 0), (8, -0.03, 0.05), (12, 0.03, -0.05))
    variants += ((6, 0.02, 0.08), (14, -0.02, 0.03), (10, 0.04, 0.06))
    goal = np.asarray(p.box_goal)
    return [p] + [p.replace(box_mass=m, box_goal=tuple(goal + (dx, 0.0, dz))) for m, dx, dz in variants]
