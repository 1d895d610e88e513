"""Forward kinematics and Jacobians of a :class:`~jaxlift.models.Chain` (standard DH).

All functions are pure, jit- and vmap-friendly, and work on one configuration ``q`` of shape
``(n,)``; batch them with ``jax.vmap``.  Frames are 4x4 homogeneous transforms in the world.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxlift.models.chain import Chain


def dh_transform(theta, d, a, alpha):
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` as a 4x4 array (arguments may be batched alike)."""
    ct, st = jnp.cos(theta), jnp.sin(theta)
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    zero, one = jnp.zeros_like(ct), jnp.ones_like(ct)
    d = jnp.broadcast_to(d, ct.shape)
    a = jnp.broadcast_to(a, ct.shape)
    sa = jnp.broadcast_to(sa, ct.shape)
    ca = jnp.broadcast_to(ca, ct.shape)
    return jnp.stack([
        jnp.stack([ct, -st * ca, st * sa, a * ct], -1),
        jnp.stack([st, ct * ca, -ct * sa, a * st], -1),
        jnp.stack([zero, sa, ca, d], -1),
        jnp.stack([zero, zero, zero, one], -1),
    ], -2)


def joint_transforms(chain: Chain, q):
    """(n, 4, 4) transforms ``T_i`` from frame ``i-1`` to frame ``i`` at configuration ``q``."""
    prismatic = jnp.asarray(chain.is_prismatic)
    theta = jnp.where(prismatic, chain.theta0, chain.theta0 + q)
    d = jnp.where(prismatic, chain.d + q, chain.d)
    return dh_transform(theta, d, chain.a, chain.alpha)


def _compose(base, transforms):
    def step(A, T):
        A = A @ T
        return A, A

    _, frames = jax.lax.scan(step, base, transforms)
    return frames


def forward_kinematics(chain: Chain, q):
    """World frames at ``q``: (n+1, 4, 4), the base (frame 0) first, then frames 1..n."""
    base = jnp.asarray(chain.base, dtype=jnp.result_type(q, float))
    frames = _compose(base, joint_transforms(chain, q))
    return jnp.concatenate([base[None], frames], axis=0)


forward_kinematics_compiled = jax.jit(forward_kinematics)
""":func:`forward_kinematics` compiled once per chain structure: for callers outside ``jit``
(building models, task parameters, pictures), where the eager ``lax.scan`` would compile anew on
every call."""


def point_position(chain: Chain, q, point, link: int = -1):
    """World position (3,) of ``point`` (3,), given in frame ``link`` (default: the last frame)."""
    frame = forward_kinematics(chain, q)[link]
    return frame[:3, :3] @ point + frame[:3, 3]


def geometric_jacobian(chain: Chain, frames, point_world, link: int = -1):
    """Linear and angular Jacobians (each (3, n)) of a point fixed to frame ``link``.

    ``frames`` are the (n+1, 4, 4) world frames from :func:`forward_kinematics` and
    ``point_world`` the point's world position (3,).  ``link`` counts frames as
    :func:`forward_kinematics` does (0 = base, n or -1 = last); joints beyond ``link`` get zero
    columns.  Column ``i``: revolute ``(z × (p − o), z)``, prismatic ``(z, 0)``, where ``z``, ``o``
    are the axis and origin of frame ``i-1`` — the axis joint ``i`` moves about or along.
    """
    n = chain.n
    link = link % (n + 1)
    z = frames[:n, :3, 2]
    o = frames[:n, :3, 3]
    prismatic = jnp.asarray(chain.is_prismatic)[:, None]
    moves = (jnp.arange(n) < link)[:, None]
    linear = jnp.where(prismatic, z, jnp.cross(z, point_world - o))
    angular = jnp.where(prismatic, 0.0, z)
    return (jnp.where(moves, linear, 0.0).T, jnp.where(moves, angular, 0.0).T)


def point_jacobian(chain: Chain, q, point, link: int = -1):
    """(3, n) Jacobian of the world position of ``point`` (given in frame ``link``) w.r.t. ``q``."""
    frames = forward_kinematics(chain, q)
    frame = frames[link]
    p = frame[:3, :3] @ point + frame[:3, 3]
    return geometric_jacobian(chain, frames, p, link)[0]


def angular_jacobian(chain: Chain, q, link: int = -1):
    """(3, n) Jacobian of frame ``link``'s world angular velocity w.r.t. ``q̇``."""
    frames = forward_kinematics(chain, q)
    return geometric_jacobian(chain, frames, frames[link][:3, 3], link)[1]
