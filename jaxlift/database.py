"""HDF5 storage of solved lifts: one row per lift (the layout is public; see the README).

A file is written whole into a temporary file beside the target and moved into place, so a
failure never leaves a half-written file nor touches an existing one.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from jaxlift import __version__
from jaxlift.dynamics import GRAVITY
from jaxlift.errors import JaxliftError

SCHEMA_VERSION = 1
TRAJECTORIES = (
    "time",
    "human_q",
    "human_qd",
    "human_qdd",
    "robot_q",
    "robot_qd",
    "robot_qdd",
    "box_q",
    "box_qd",
    "box_qdd",
    "human_tau",
    "robot_tau",
    "box_residual",
    "human_wrench",
    "robot_wrench",
    "hand_error",
    "flange_error",
)
SCALARS = ("objective", "objective_physical", "max_violation", "iterations", "solve_time_s", "compile_time_s")


def _task_columns(results) -> dict[str, np.ndarray]:
    columns: dict[str, list] = {}
    for r in results:
        for name, value in dataclasses.asdict(r.task).items():
            columns.setdefault(name, []).append(value)
    out = {}
    for name, values in columns.items():
        if isinstance(values[0], str):
            out[name] = np.array([v.encode() for v in values], dtype="S16")
        else:
            out[name] = np.asarray(values, dtype=np.float64)
    return out


def write_lifts(path: str | Path, results) -> Path:
    """Write ``results`` (a list of :class:`jaxlift.lift.LiftResult` of one config and solver) to
    a new HDF5 file at ``path`` (replacing it only once the new file is complete)."""
    import h5py

    from jaxlift import models

    if not results:
        raise JaxliftError("no lifts to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(results)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["jaxlift_version"] = __version__
            f.attrs["solver"] = results[0].solver
            f.attrs["problem_config"] = json.dumps(dataclasses.asdict(results[0].config))
            f.attrs["gravity"] = np.asarray(GRAVITY)
            robot = models.sawyer()
            f.attrs["robot_model"] = json.dumps(
                {
                    k: np.asarray(getattr(robot, k)).tolist()
                    for k in (
                        "theta0",
                        "d",
                        "a",
                        "alpha",
                        "mass",
                        "com",
                        "inertia",
                        "q_lower",
                        "q_upper",
                        "tau_min",
                        "tau_max",
                        "qd_max",
                    )
                }
                | {"joint_names": list(robot.joint_names)}
            )
            options = {"chunks": True, "compression": "gzip", "compression_opts": 4}
            task = f.create_group("task")
            for name, column in _task_columns(results).items():
                task.create_dataset(name, data=column, maxshape=(None, *column.shape[1:]), **options)
            f.create_dataset(
                "status",
                data=np.array([r.status.encode() for r in results], dtype="S32"),
                maxshape=(None,),
                **options,
            )
            for name in SCALARS:
                data = np.array([getattr(r, name) for r in results])
                f.create_dataset(name, data=data, maxshape=(None,), **options)
            x = np.stack([r.x for r in results])
            f.create_dataset("x", data=x, maxshape=(None, x.shape[1]), **options)
            traj = f.create_group("trajectories")
            for name in TRAJECTORIES:
                data = np.stack([getattr(r, name) for r in results])
                traj.create_dataset(name, data=data, maxshape=(None, *data.shape[1:]), **options)
            f.attrs["n_lifts"] = n
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
