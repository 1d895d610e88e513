"""An independent inverse dynamics: Euler-Lagrange by autodiff of the energies.

Only forward kinematics is shared with the code under test; velocities, the mass matrix, the
Coriolis and gravity terms come from differentiating K and V, and the external wrench enters
through the autodiff Jacobians of the point's position and of the last link's angular velocity.
"""

import jax
import jax.numpy as jnp

from jaxlift.kinematics import forward_kinematics


def _link_motion(chain, q, qd):
    frames, dframes = jax.jvp(lambda x: forward_kinematics(chain, x)[1:], (q,), (qd,))
    return frames, dframes


def _unskew(W):
    return jnp.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def kinetic_energy(chain, q, qd):
    frames, dframes = _link_motion(chain, q, qd)
    R, Rdot = frames[:, :3, :3], dframes[:, :3, :3]
    v_com = dframes[:, :3, 3] + jnp.einsum("nij,nj->ni", Rdot, chain.com)
    omega_body = _unskew(jnp.einsum("nji,njk->nik", R, Rdot))
    translational = 0.5 * jnp.sum(chain.mass * jnp.sum(v_com**2, -1))
    rotational = 0.5 * jnp.einsum("ni,nij,nj->", omega_body, chain.inertia, omega_body)
    return translational + rotational


def potential_energy(chain, q, gravity):
    frames = forward_kinematics(chain, q)[1:]
    com_world = jnp.einsum("nij,nj->ni", frames[:, :3, :3], chain.com) + frames[:, :3, 3]
    return -jnp.sum(chain.mass * (com_world @ jnp.asarray(gravity)))


def last_angular_velocity(chain, q, qd):
    frames, dframes = _link_motion(chain, q, qd)
    return _unskew(dframes[-1, :3, :3] @ frames[-1, :3, :3].T)


def euler_lagrange(chain, q, qd, qdd, gravity, force=None, moment=None, point=None):
    def lagrangian(q, qd):
        return kinetic_energy(chain, q, qd) - potential_energy(chain, q, gravity)

    dL_dqd = jax.grad(lagrangian, argnums=1)
    mass_matrix = jax.jacfwd(dL_dqd, argnums=1)(q, qd)
    mixed = jax.jacfwd(dL_dqd, argnums=0)(q, qd)
    tau = mass_matrix @ qdd + mixed @ qd - jax.grad(lagrangian, argnums=0)(q, qd)
    if force is not None:
        def point_world(q):
            frame = forward_kinematics(chain, q)[-1]
            return frame[:3, :3] @ point + frame[:3, 3]

        Jp = jax.jacfwd(point_world)(q)
        Jw = jax.jacfwd(lambda v: last_angular_velocity(chain, q, v))(qd)
        tau = tau - Jp.T @ force - Jw.T @ moment
    return tau
