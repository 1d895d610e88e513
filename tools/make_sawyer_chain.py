"""Regenerate jaxlift/models/data/sawyer.json from the reference DH table and URDF inertials.

Usage: python tools/make_sawyer_chain.py ../shared/reference/sawyer_dh_from_urdf.json

The arm rows are copied at full precision (they reproduce the URDF frames to 3e-11); the head
(head_pan locked at 0) is lumped onto link right_l0; right_arm_base_link's URDF inertial rides on
the last global link, whose frame is right_arm_base_link.  Joint and speed limits and efforts are
the URDF's.
"""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from jaxlift.models.chain import combine_inertials  # noqa: E402

ref = json.loads(Path(sys.argv[1]).read_text())
dh = ref["dh"]
links = ref["links_in_dh_frames"]
head = ref["head_in_dh_frame_1_at_head_pan_0"]
lower = [-3.0503, -3.8095, -3.0426, -3.0439, -2.9761, -2.9761, -4.7124]
upper = [3.0503, 2.2736, 3.0426, 3.0439, 2.9761, 2.9761, 4.7124]
effort = [80.0, 80.0, 40.0, 40.0, 9.0, 9.0, 9.0]
velocity = [1.74, 1.328, 1.957, 1.957, 3.485, 3.485, 4.545]
half_pi = np.pi / 2
zero3 = [[0.0] * 3 for _ in range(3)]
joints = []
for k, axis in enumerate("xyz"):
    joints.append({
        "name": f"global_{axis}", "type": "prismatic",
        "theta0": half_pi if k < 2 else 0.0, "d": 0.0, "a": 0.0, "alpha": half_pi if k < 2 else 0.0,
        "q_lower": -0.5, "q_upper": 0.5, "tau_max": None, "qd_max": None,
        "mass": 0.0, "com": [0.0, 0.0, 0.0], "inertia": zero3,
    })
# right_arm_base_link inertial (URDF, frame right_arm_base_link = global frame 3)
joints[2].update({
    "mass": 2.0687, "com": [-0.0006241, -2.8025e-05, 0.065404],
    "inertia": [[0.0067599, -4.2024e-05, -6.1904e-07],
                [-4.2024e-05, 0.0067877, 1.5888e-05],
                [-6.1904e-07, 1.5888e-05, 0.0074031]],
})
for i in range(7):
    link = links[f"right_l{i}"]
    m, c, inertia = link["mass"], np.array(link["com"]), np.array(link["I_com"])
    if i == 0:
        m, c, inertia = combine_inertials([m, head["mass"]], [c, head["com"]],
                                          [inertia, head["I_com"]])
    joints.append({
        "name": f"right_j{i}", "type": "revolute",
        "theta0": dh["theta_offset"][i], "d": dh["d"][i], "a": dh["a"][i], "alpha": dh["alpha"][i],
        "q_lower": lower[i], "q_upper": upper[i], "tau_max": effort[i], "qd_max": velocity[i],
        "mass": float(m), "com": [float(x) for x in c],
        "inertia": [[float(x) for x in row] for row in 0.5 * (inertia + inertia.T)],
    })
out = {
    "format": "jaxlift-chain/1",
    "name": "sawyer",
    "source": "Rethink Robotics sawyer_description URDF via the URDF-consistent DH table; head "
              "(head_pan = 0) lumped onto right_l0; right_arm_base_link inertial on global_z",
    "convention": "standard DH: T_i = Rz(theta0 + q) Tz(d [+ q if prismatic]) Tx(a) Rx(alpha); "
                  "SI units; com and inertia (about the com) in the link's DH frame; "
                  "null limits mean unlimited. Frame 3 (after global_z) is right_arm_base_link, "
                  "frame 10 the right_hand flange.",
    "base": np.eye(4).tolist(),
    "joints": joints,
}
dest = Path(__file__).resolve().parents[1] / "jaxlift/models/data/sawyer.json"
dest.write_text(json.dumps(out, indent=1) + "\n")
print("wrote", dest)
