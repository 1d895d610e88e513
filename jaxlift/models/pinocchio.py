"""The same chain as a Pinocchio model, to check our dynamics against Pinocchio's RNEA.

Needs the ``pin`` package (extra ``dev``).  In standard DH, frame ``i`` is
``frame_{i-1} · Rz(theta0_i) Tz(d0_i) · J_i(q_i) · Tx(a_i) Rx(alpha_i)`` where ``J_i`` is a rotation
about or a translation along z (they commute with the first two factors).  Pinocchio joint ``i``
is therefore placed at ``Tx(a_{i-1}) Rx(alpha_{i-1}) Rz(theta0_i) Tz(d0_i)`` in its parent joint's
frame (``base · Rz(theta0_1) Tz(d0_1)`` for the first), and body ``i``'s inertia is moved into the
joint frame by ``Tx(a_i) Rx(alpha_i)``.  The last joint also carries a frame ``"tip"`` = DH frame n.
"""

from __future__ import annotations

import numpy as np

from jaxlift.dynamics import GRAVITY
from jaxlift.models.chain import Chain


def _rz_tz(theta, d):
    import pinocchio as pin

    c, s = np.cos(theta), np.sin(theta)
    return pin.SE3(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.array([0, 0, d]))


def _tx_rx(a, alpha):
    import pinocchio as pin

    c, s = np.cos(alpha), np.sin(alpha)
    return pin.SE3(np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]]), np.array([a, 0, 0]))


def to_pinocchio(chain: Chain, gravity=GRAVITY):
    """A ``pinocchio.Model`` with one RZ / PZ joint per DH row; joint ``i`` has ``q`` index ``i``."""
    import pinocchio as pin

    model = pin.Model()
    model.gravity = pin.Motion(np.asarray(gravity, float), np.zeros(3))
    parent = 0
    previous = pin.SE3(np.asarray(chain.base, float))
    for i in range(chain.n):
        joint = pin.JointModelPZ() if chain.joint_types[i] == "prismatic" else pin.JointModelRZ()
        placement = previous * _rz_tz(float(chain.theta0[i]), float(chain.d[i]))
        parent = model.addJoint(parent, joint, placement, chain.joint_names[i])
        to_dh = _tx_rx(float(chain.a[i]), float(chain.alpha[i]))
        inertia = pin.Inertia(float(chain.mass[i]), np.asarray(chain.com[i], float),
                              np.asarray(chain.inertia[i], float))
        model.appendBodyToJoint(parent, to_dh.act(inertia), pin.SE3.Identity())
        previous = to_dh
    model.addFrame(pin.Frame("tip", parent, 0, previous, pin.FrameType.OP_FRAME))
    return model


def rnea(model, q, qd, qdd, force=None, moment=None, point=None):
    """Pinocchio RNEA with an optional world wrench on the last joint's body.

    ``force`` / ``moment`` (3,) are world-frame and act on the body at ``point`` (3,), given in
    the tip frame (DH frame n); returns the (n,) generalized forces.
    """
    import pinocchio as pin

    data = model.createData()
    q, qd, qdd = (np.asarray(x, float) for x in (q, qd, qdd))
    if force is None:
        return pin.rnea(model, data, q, qd, qdd).copy()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    tip = data.oMf[model.getFrameId("tip")]
    p_world = tip.act(np.asarray(point, float))
    world = pin.Force(np.asarray(force, float), np.asarray(moment, float) + np.cross(p_world, force))
    last = model.njoints - 1
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    fext[last] = data.oMi[last].actInv(world)
    return pin.rnea(model, data, q, qd, qdd, fext).copy()
