"""The 13-DOF human arm of the seed paper (Table 1), scaled by de Leva (1996) anthropometry.

Joints (``jaxlift/models/data/human_arm.json`` holds the rows, limits and the note on each):
3 global translations of the pelvis (``global_x`` forward, ``global_y`` left, ``global_z`` up from
standing hip height), 3 trunk rotations at the hip centre (lateral bending, flexion, axial
rotation), 3 at the right shoulder (abduction, flexion, internal rotation), elbow flexion, forearm
pronation, wrist ulnar deviation and wrist flexion.  Frame 13 is the grasp point of the right hand.

Zero posture: upright, arm hanging at the side, elbow straight, palm facing the body's midline.
Every positive angle has its anatomical name (shoulder flexion raises the arm forward, etc.).  To
get there from Table 1 three joint axes are flipped (shoulder abduction, elbow, pronation: in the
table as printed, positive angles adduct the shoulder, extend the elbow and supinate the right
forearm); a flip of joint ``i``'s axis adds π to ``alpha_{i-1}``, negates ``theta0_i`` and ``d_i``
and subtracts π from ``alpha_i``, leaving every frame at zero unchanged.  Table 1's rows 7-9 read,
in joint order, abduction, flexion, internal rotation (not flexion first).

Segment lengths (stature ``H``):
``L1`` hip height = 0.530 H (Winter, *Biomechanics and Motor Control of Human Movement*, Fig. 4.1;
de Leva gives no leg lengths); ``L2`` mid-hip to mid-shoulder, ``L4`` upper arm, ``L5`` forearm,
``L6`` wrist to third metacarpale (the grasp point) from de Leva Table 4 by sex; ``L3`` half the
shoulder width = 0.1295 H (Winter's 0.259 H).  Masses are de Leva's fractions of body mass; each
segment's CoM lies on the line between its endpoints; its inertia is diagonal in the anatomical
axes with de Leva's radii of gyration (sagittal = about the anteroposterior axis, transverse =
about the mediolateral axis, longitudinal).  Link 6 carries trunk + head (the head's CoM above the
mid-shoulder point by half its length), link 9 the upper arm, link 10 the forearm, link 13 the
hand; the left arm and the legs are not modelled.

Limits: ranges of motion and strengths from ``shared/reference/README.md`` (AAOS; isometric
strength of young adults); shoulder abduction 55 N·m and rotation 35 N·m are the reference's
stated guesses; the trunk's limits (±35° bending, −25..80° flexion, ±45° rotation; 150 / 220 /
150 / 80 N·m) are not in the reference and are assumptions of ours.  For ``sex="female"`` every
strength is scaled by 0.6 (the reference gives "half to two thirds" for the shoulder; we apply it
throughout).  The elbow's strength scales with body mass (0.78 / 0.67 N·m per kg).
"""

from __future__ import annotations

import csv
import io

import jax
import numpy as np

from jaxlift.arrays import as_float, is_traced, namespace, with_entry
from jaxlift.errors import JaxliftError
from jaxlift.models._template import evaluate, read_data, read_json
from jaxlift.models.chain import Chain, combine_inertials, make_chain
from jaxlift.models.placement import PAPER_TO_WORLD, placement

HIP_HEIGHT_OVER_STATURE = 0.530
SHOULDER_WIDTH_OVER_STATURE = 0.259
FEMALE_STRENGTH_FACTOR = 0.6
HEIGHT_RANGE = (1.2, 2.3)
MASS_RANGE = (30.0, 200.0)
SEXES = ("male", "female")


def deleva_table() -> dict[tuple[str, str], dict[str, float]]:
    """de Leva (1996) Table 4 subset keyed by ``(segment, sex)`` (see the data file's header)."""
    lines = [ln for ln in read_data("deleva1996.csv").splitlines() if not ln.startswith("#")]
    table = {}
    for row in csv.DictReader(io.StringIO("\n".join(lines))):
        key = (row.pop("segment"), row.pop("sex"))
        table[key] = {k: float(v) for k, v in row.items()}
    return table


def _segment_lengths(height: float, sex: str, table) -> dict[str, float]:
    def seg(name):
        return table[(name, sex)]["length_over_stature"] * height

    return {
        "L1": HIP_HEIGHT_OVER_STATURE * height,
        "L2": seg("trunk"),
        "L3": 0.5 * SHOULDER_WIDTH_OVER_STATURE * height,
        "L4": seg("upper_arm"),
        "L5": seg("forearm"),
        "L6": seg("hand"),
    }


def human_arm(height: float = 1.75, mass: float = 75.0, sex: str = "male", *,
              position=(0.0, 0.0, 0.0), yaw: float = 0.0) -> Chain:
    """The 13-DOF right arm of a human of ``height`` (m), body ``mass`` (kg) and ``sex``.

    ``position`` (m) is the point on the floor below the hip centre (between the feet) and ``yaw``
    (rad) the direction the human faces (0 = world +x).  Lengths, inertials and limits: see the
    module docstring.  ``height``, ``mass`` and ``position`` may be JAX tracers (the chain as a
    function of them, for :mod:`jaxlift.sensitivity`; :mod:`jaxlift.arrays`).
    """
    height, mass = as_float(height), as_float(mass)
    if not is_traced(height) and not HEIGHT_RANGE[0] <= height <= HEIGHT_RANGE[1]:
        raise JaxliftError(f"human height must be within {HEIGHT_RANGE} m, got {height}")
    if not is_traced(mass) and not MASS_RANGE[0] <= mass <= MASS_RANGE[1]:
        raise JaxliftError(f"human mass must be within {MASS_RANGE} kg, got {mass}")
    if sex not in SEXES:
        raise JaxliftError(f"sex must be one of {SEXES}, got {sex!r}")
    table = deleva_table()
    lengths = _segment_lengths(height, sex, table)
    names = dict(lengths, M=mass, S=1.0 if sex == "male" else FEMALE_STRENGTH_FACTOR)
    template = read_json("human_arm.json")
    joints = template["joints"]
    columns: dict[str, list] = {k: [] for k in (
        "joint_names", "joint_types", "theta0", "d", "a", "alpha",
        "q_lower", "q_upper", "tau_min", "tau_max", "qd_max", "joint_roles")}
    for j in joints:
        columns["joint_names"].append(j["name"])
        columns["joint_types"].append(j["type"])
        columns["joint_roles"].append(j["role"])
        for key in ("theta0", "d", "a", "alpha"):
            columns[key].append(evaluate(j[key], names))
        unit = np.pi / 180 if j["type"] == "revolute" else 1.0
        columns["q_lower"].append(unit * evaluate(j["q_lower"], names))
        columns["q_upper"].append(unit * evaluate(j["q_upper"], names))
        tau_max = evaluate(j["tau_max"], names)
        tau_min = evaluate(j["tau_min"], names)
        columns["tau_max"].append(np.inf if tau_max is None else tau_max)
        columns["tau_min"].append(-np.inf if tau_min is None else tau_min)
        qd_max = evaluate(j.get("qd_max"), names)
        columns["qd_max"].append(np.inf if qd_max is None else unit * qd_max)
    n = len(joints)
    zeros = dict(mass=np.zeros(n), com=np.zeros((n, 3)), inertia=np.zeros((n, 3, 3)))
    skeleton = make_chain(name="human_arm", base=PAPER_TO_WORLD, **columns, **zeros)
    inertials = _segment_inertials(skeleton, lengths, height, mass, sex, table)
    return make_chain(name="human_arm", base=placement(position, yaw), **columns, **inertials)


def _segment_inertials(skeleton: Chain, lengths, height, mass, sex, table) -> dict:
    """Per-link mass, CoM and inertia, from segments laid out in the zero posture.

    ``skeleton`` stands at the origin facing +x, so world axes are anatomical axes here:
    x anteroposterior (sagittal axis), y mediolateral (transverse axis), z longitudinal.
    """
    from jaxlift.kinematics import forward_kinematics_compiled as forward_kinematics

    xp = namespace(skeleton, lengths, height, mass)
    with jax.ensure_compile_time_eval():  # a constant skeleton stays concrete inside a trace
        frames = xp.asarray(forward_kinematics(skeleton, np.zeros(skeleton.n)))
    origin = frames[:, :3, 3]
    hip = origin[skeleton.index("global_z") + 1]
    shoulder = origin[skeleton.index("trunk_rotation") + 1]
    elbow = origin[skeleton.index("shoulder_internal_rotation") + 1]
    wrist = origin[skeleton.index("forearm_pronation") + 1]
    grasp = origin[-1]
    up = np.array([0.0, 0.0, 1.0])
    mid_shoulder = hip + up * lengths["L2"]
    head_length = table[("head", "male")]["length_over_stature"] * height
    vertex = mid_shoulder + up * head_length
    segments = [  # (de Leva segment, proximal end, distal end, link joint)
        ("trunk", mid_shoulder, hip, "trunk_rotation"),
        ("head", vertex, mid_shoulder, "trunk_rotation"),
        ("upper_arm", shoulder, elbow, "shoulder_internal_rotation"),
        ("forearm", elbow, wrist, "elbow_flexion"),
        ("hand", wrist, grasp, "wrist_flexion"),
    ]
    per_link: dict[int, list] = {}
    for name, proximal, distal, joint in segments:
        row = table[(name, "male" if name == "head" else sex)]
        length = xp.linalg.norm(distal - proximal)
        m = row["mass_frac"] * mass
        com = proximal + row["com_frac"] * (distal - proximal)
        radii = np.array([row["r_sag"], row["r_trans"], row["r_long"]]) * length
        per_link.setdefault(skeleton.index(joint) + 1, []).append((m, com, xp.diag(m * radii**2)))
    n = skeleton.n
    out = dict(mass=np.zeros(n), com=np.zeros((n, 3)), inertia=np.zeros((n, 3, 3)))
    for frame_index, parts in per_link.items():
        m, com, inertia = combine_inertials(*zip(*parts, strict=True))
        R, o = frames[frame_index, :3, :3], frames[frame_index, :3, 3]
        k = frame_index - 1
        out["mass"] = with_entry(out["mass"], k, m)
        out["com"] = with_entry(out["com"], k, R.T @ (com - o))
        out["inertia"] = with_entry(out["inertia"], k, R.T @ inertia @ R)
    return out
