"""The ``jaxlift`` command line.

Bad input ends with a one-line ``jaxlift: error: …`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from jaxlift import __version__
from jaxlift.errors import JaxliftError

CACHE_DIR = Path(os.environ.get("JAXLIFT_CACHE_DIR", Path.home() / ".cache" / "jaxlift" / "jax"))
"""Persistent XLA compilation cache of the CLI (override with ``JAXLIFT_CACHE_DIR``)."""

SAMPLE_HUMAN_POSTURE_DEG = {
    "trunk_flexion": 25, "trunk_rotation": 10, "shoulder_abduction": 20, "shoulder_flexion": 60,
    "shoulder_internal_rotation": 20, "elbow_flexion": 70, "forearm_pronation": 40, "wrist_flexion": 15,
}
"""A lifting-like posture for pictures, degrees (joints not named stay at zero)."""


def enable_compilation_cache(directory: Path = CACHE_DIR) -> None:
    """Turn on JAX's persistent compilation cache in ``directory``."""
    import jax

    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def human_sample_posture(chain) -> np.ndarray:
    q = np.zeros(chain.n)
    for name, degrees in SAMPLE_HUMAN_POSTURE_DEG.items():
        q[chain.index(name)] = np.deg2rad(degrees)
    return q


def cmd_models(args) -> int:
    """Describe the three default chains and draw them at zero and at a sample posture."""
    from jaxlift import models
    from jaxlift.models.box import DEFAULT_SIZE
    from jaxlift.models.sawyer import neutral_configuration
    from jaxlift.plots import joint_directions_figure, model_figure

    human = models.human_arm(args.height, args.mass, args.sex)
    robot = models.sawyer()
    box = models.box(args.box_mass)
    for chain in (human, robot, box):
        print(f"{chain.name}: {chain.n} DOFs, {float(np.sum(chain.mass)):.2f} kg")
        for i, name in enumerate(chain.joint_names):
            unit = "m" if chain.joint_types[i] == "prismatic" else "deg"
            scale = 1.0 if unit == "m" else 180 / np.pi
            print(f"  {name:28s} [{chain.q_lower[i] * scale:8.1f}, {chain.q_upper[i] * scale:8.1f}] {unit:3s}"
                  f"  tau [{chain.tau_min[i]:7.1f}, {chain.tau_max[i]:6.1f}]  link {chain.mass[i]:6.3f} kg")
    q_box = np.array([0.65, 0.0, 0.9, 0.2, -0.3, 0.5])
    human_q = human_sample_posture(human)
    out = Path(args.out)
    files = []
    files += model_figure(out / "human_arm", [
        ("human arm, zero posture (arrows: positive axes of joints 4-13)",
         [(human, np.zeros(human.n), "C0", None)], (15, -35)),
        ("human arm, sample posture", [(human, human_q, "C0", None)], (15, -35)),
    ])
    elbow_bent = np.zeros(human.n)
    elbow_bent[human.index("elbow_flexion")] = np.pi / 2
    front, side, top = (10, -20), (5, -90), (60, -30)
    moves = [("trunk_lateral_bending", np.zeros(human.n), (5, 0)),
             ("trunk_flexion", np.zeros(human.n), side),
             ("trunk_rotation", elbow_bent, top),
             ("shoulder_abduction", np.zeros(human.n), (5, 0)),
             ("shoulder_flexion", np.zeros(human.n), side),
             ("shoulder_internal_rotation", elbow_bent, top),
             ("elbow_flexion", np.zeros(human.n), side),
             ("forearm_pronation", elbow_bent, front),
             ("wrist_ulnar_deviation", np.zeros(human.n), side),
             ("wrist_flexion", np.zeros(human.n), (5, 0))]
    files += joint_directions_figure(out / "human_joint_directions", human, moves)
    files += model_figure(out / "sawyer", [
        ("Sawyer, all joints at zero", [(robot, np.zeros(robot.n), "C1", None)], (20, 60)),
        ("Sawyer, neutral pose", [(robot, neutral_configuration(), "C1", None)], (20, 60)),
    ])
    files += model_figure(out / "box", [
        ("box at zero", [(box, np.zeros(box.n), "C2", DEFAULT_SIZE)], (25, -60)),
        ("box moved and turned", [(box, q_box, "C2", DEFAULT_SIZE)], (25, -60)),
    ])
    files += model_figure(out / "scene", [
        ("human, Sawyer and box in the world", [
            (human, human_q, "C0", None), (robot, neutral_configuration(), "C1", None),
            (box, np.array([0.65, 0.0, 0.75, 0, 0, 0]), "C2", DEFAULT_SIZE)], (20, -70)),
    ])
    for f in files:
        print(f"wrote {f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxlift",
        description="Optimal human-robot collaborative lifts (seed: Arefeen & Xiang, IDETC 2021), in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"jaxlift {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    models = sub.add_parser("models", help="describe and draw the human, Sawyer and box models")
    models.add_argument("--out", default="figures", help="directory for the pictures (default: figures)")
    models.add_argument("--height", type=float, default=1.75, help="human stature, m (default 1.75)")
    models.add_argument("--mass", type=float, default=75.0, help="human body mass, kg (default 75)")
    models.add_argument("--sex", default="male", choices=["male", "female"], help="default: male")
    models.add_argument("--box-mass", type=float, default=10.0, help="box mass, kg (default 10)")
    models.set_defaults(func=cmd_models)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    enable_compilation_cache()
    try:
        return args.func(args)
    except JaxliftError as err:
        print(f"jaxlift: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxlift: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
