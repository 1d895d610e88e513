"""The derivatives of the lifting NLP (:class:`jaxlift.problem.LiftProblem`): the chain rule of
:meth:`Derivatives.linearize` and :meth:`Derivatives.lagrangian_hessian`.  Per time point, the
*reduced inputs* are A (3, n_agent): q, q̇, q̈ (rows) of the agents' DOFs that x moves (the
human's, then the robot's: their chains' ``free`` joints, 11 and 7 by default), B (3, 6): the
box's, and w (6,): the human wrench.  pointwise splits into three blocks, each differentiated
only w.r.t. its own inputs:

    human (A_h (3, 11), w)   -> y_h = (τ_h actuated (10), hand (3))
    box   (B, w)             -> y_b = (grasp points (6), robot wrench w_r (6))
    robot (A_r (3, 7), w_r)  -> y_r = (τ_r actuated (7), flange (3))

and the outputs (residuals, eq, ineq) are affine in Y = (y_h, y_r, y_b, q_b, q̇_b) (47, by
default; ``LiftProblem.y_slices``).  The Lagrangian's Hessian is then the exact Gauss-Newton
part plus Σ ȳᵢ ∇² Yᵢ (ȳ = ∂L/∂Y), block by block.  Each block is rigid-body dynamics:
τ = M(q) q̈ + c(q, q̇) + g(q) + Jᵀ(q) w with c quadratic in q̇, the tips and grasp points
depend on q alone, w_r = G_r(q)⁻¹ (τ_box − G_h(q) w) — so only q and q̇ need Hessian-vector
products, and the rest vanishes (:func:`_block_hessian`).  The agents' ȳ · τ is evaluated by
:func:`~jaxlift.dynamics.weighted_inverse_dynamics` (one recursion, no torques), and its q̇
block ∂²/∂q̇² in closed form (:func:`~jaxlift.dynamics.velocity_hessian`), so their products
run along q only.  x maps to A and B through the B-spline bases, to w by a scale.

:class:`Derivatives` holds them as methods of the problem (it is :class:`LiftProblem`'s base):
they use its physics (``_agent``, ``_box``, ``_outputs``), its layout and its B-spline bases.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.dynamics import velocity_hessian
from jaxlift.kinematics import forward_kinematics

if TYPE_CHECKING:
    from jaxlift.problem import LiftParams


def _jacobian(f, *args, rows: slice = slice(None)):
    """``f(*args)`` (a vector) and its Jacobians w.r.t. each of ``args``, by reverse mode (each
    block of :meth:`LiftProblem.pointwise` has fewer outputs than inputs); only the rows
    ``rows`` are computed, the others are zero."""
    y, pullback = jax.vjp(f, *args)
    n = y.shape[0]
    start, stop, _ = rows.indices(n)
    Js = jax.vmap(pullback)(jnp.eye(n, dtype=y.dtype)[start:stop])
    return y, tuple(jnp.pad(J, [(start, n - stop)] + [(0, 0)] * (J.ndim - 1)) for J in Js)


def _block_hessian(f, P, w, K=None):
    """Hessian of a block's scalar ``f(P, w)`` w.r.t. (P (3, n): q, q̇, q̈; w (6,): a wrench), as
    ``(H_PP (3, n, 3, n), H_Pw (3, n, 6), H_ww (6, 6))``, for ``f`` of the form of a weighted
    inverse dynamics: ``f = ½ q̇ᵀ K(q) q̇ + l(q) q̇ + h(q, q̈, w)`` with ``h`` linear in (q̈, w)
    jointly (τ = M(q) q̈ + c(q, q̇) + g(q) + J(q)ᵀ w, c quadratic in q̇; tips and grasp points
    depend on q alone).  So the second derivatives vanish among (q̈, w) and between q̇ and (q̈, w);
    the rows of q come from Hessian-vector products along them (forward over reverse, one batch),
    and ``K = ∂²f/∂q̇²`` (n, n) is taken as given (the agents':
    :func:`~jaxlift.dynamics.velocity_hessian`) or else from n more products along q̇."""
    m = P.shape[1]
    n_P = P.size
    n = n_P + w.shape[0]

    def scalar(v):
        return f(v[:n_P].reshape(P.shape), v[n_P:])

    v = jnp.concatenate([P.ravel(), w])
    eye = jnp.eye(n, dtype=v.dtype)
    directions = m if K is not None else 2 * m
    hvp = jax.vmap(lambda e: jax.jvp(jax.grad(scalar), (v,), (e,))[1])(eye[:directions])  # H[q (, q̇), :]
    rows = hvp[:m]  # H[q, :] (m, n)
    if K is None:
        K = hvp[m:, m : 2 * m]
    zero = jnp.zeros((m, m), v.dtype)
    H_q = rows[:, :n_P].reshape(m, 3, m)
    H_PP = jnp.stack(  # (d, a, e, b): the rows of q̇ and q̈ are the transposed columns of q's, and K
        [H_q, jnp.stack([H_q[:, 1].T, K, zero], axis=1), jnp.stack([H_q[:, 2].T, zero, zero], axis=1)]
    )
    H_Pw = jnp.stack([rows[:, n_P:], jnp.zeros((m, n - n_P), v.dtype), jnp.zeros((m, n - n_P), v.dtype)])
    return H_PP, H_Pw, jnp.zeros((n - n_P, n - n_P), v.dtype)


def _pad_agent(X, widths_of_agent: tuple[int, int], axes):
    """Zero-pad the agent axes ``axes`` of ``X`` from one agent's moved DOFs to all agents'
    (human first): ``widths_of_agent`` = (DOFs before, after)."""
    widths = [widths_of_agent if i in axes else (0, 0) for i in range(X.ndim)]
    return jnp.pad(X, widths)


def _box_selection(n_box: int) -> np.ndarray:
    """d(Y rows q_b, q̇_b) / d(box inputs (3, n_box)): selections (2 n_box, 3, n_box)."""
    E = np.zeros((2 * n_box, 3, n_box))
    E[np.arange(n_box), 0, np.arange(n_box)] = 1.0
    E[n_box + np.arange(n_box), 1, np.arange(n_box)] = 1.0
    return E


class PointJacobians(NamedTuple):
    """What :meth:`LiftProblem.linearize_with_jacobians` finds at each time point and
    :meth:`LiftProblem.lagrangian_hessian` can reuse at the same ``x`` (leading axis: time
    points).  Y: (n_time, 47) the blocks' values; J_A (n_time, 47, 3, 18), J_B (n_time, 47, 3, 6),
    J_w (n_time, 47, 6): their Jacobians w.r.t. the reduced inputs; Jr_wr (n_time, 10, 6): the
    robot block's w.r.t. its wrench w_r."""

    Y: jax.Array
    J_A: jax.Array
    J_B: jax.Array
    J_w: jax.Array
    Jr_wr: jax.Array


class _PointHessian(NamedTuple):
    """Blocks of a per-time-point Hessian w.r.t. the reduced inputs (A: the agents' q, q̇, q̈
    (3, 18), B: the box's (3, 6), w: the human wrench (6,))."""

    AA: jax.Array  # (3, 18, 3, 18)
    AB: jax.Array  # (3, 18, 3, 6)
    Aw: jax.Array  # (3, 18, 6)
    BB: jax.Array  # (3, 6, 3, 6)
    Bw: jax.Array  # (3, 6, 6)
    ww: jax.Array  # (6, 6)


class Derivatives:
    """The Jacobians and Hessians of :class:`~jaxlift.problem.LiftProblem` (its base class)."""

    def _bases(self, params: LiftParams):
        """(n_time, 3, n_free) basis of the agents' and (n_time, 3, n_free_box − 2) of the box's
        interior parameters: ∂(q, q̇, q̈)[t] / ∂z."""
        T = params.duration
        agent = jnp.stack([B / T**d for d, B in enumerate(self.agent_basis)], 1)
        box = jnp.stack([B[:, 1:-1] / T**d for d, B in enumerate(self.box_basis)], 1)
        return agent, box

    def _blocks(self, u, params: LiftParams):
        """The three blocks of :meth:`pointwise` at inputs ``u`` as functions of their reduced
        inputs (the fixed DOFs are taken from ``u``), and those inputs."""
        qh, qhd, qhdd, qr, qrd, qrdd, qb, qbd, qbdd, w = self._split_inputs(u, params)
        Uh, Ur = jnp.stack([qh, qhd, qhdd]), jnp.stack([qr, qrd, qrdd])
        h_free, r_free = self.human.free, self.robot.free

        def human(Ah, w):
            tau, hand = self._agent(params.human, *Uh.at[:, h_free].set(Ah), w)
            return jnp.concatenate([tau[self.human.actuated], hand])

        def robot(Ar, w_r):
            tau, flange = self._agent(params.robot, *Ur.at[:, r_free].set(Ar), w_r)
            return jnp.concatenate([tau[self.robot.actuated], flange])

        def box(B, w):
            points, w_r = self._box(params, *B, w)
            return jnp.concatenate([points.ravel(), w_r])

        return (human, Uh[:, h_free]), (robot, Ur[:, r_free]), (box, jnp.stack([qb, qbd, qbdd])), w

    def _agent_powers(self, u, params: LiftParams):
        """For the human and the robot, ``(power, velocity_hessian)``: ``power(A, wrench, y) = y ·
        human(A_h, w)`` (or ``robot(A_r, w_r)``) of :meth:`_blocks`, by :meth:`_agent_power`, and
        ``velocity_hessian(y)`` its ``∂²/∂q̇²`` over the block's DOFs (it depends on q alone, which
        is ``u``'s: :func:`~jaxlift.dynamics.velocity_hessian`)."""
        qh, qhd, qhdd, qr, qrd, qrdd, *_ = self._split_inputs(u, params)
        Uh, Ur = jnp.stack([qh, qhd, qhdd]), jnp.stack([qr, qrd, qrdd])

        def agent(chain, U, free, physical):
            def tau_weights(y):
                return jnp.zeros(chain.n, y.dtype).at[physical].set(y[:-3])

            def power(A, wrench, y):
                return self._agent_power(chain, *U.at[:, free].set(A), wrench, tau_weights(y), y[-3:])

            frames = forward_kinematics(chain, U[0])

            def velocity(y):
                return velocity_hessian(chain, frames, tau_weights(y))[free, free]

            return power, velocity

        return (
            agent(params.human, Uh, self.human.free, self.human.actuated),
            agent(params.robot, Ur, self.robot.free, self.robot.actuated),
        )

    def _flat_outputs(self, Y, sqrt_weight, params: LiftParams):
        """``(residuals, eq, ineq)`` from the block values ``Y`` (n_y,) of :meth:`_point_jacobians`."""
        cuts = [sl.stop for sl in self.y_slices.values()][:-1]
        tau_hp, hand, tau_rp, flange, points, w_r, qb, qbd = jnp.split(Y, np.asarray(cuts))
        residuals, _, eq, ineq = self._outputs(
            tau_hp, hand, tau_rp, flange, points.reshape(2, 3), w_r, qb, qbd, sqrt_weight, params
        )
        return residuals, eq, ineq

    def _point_jacobians(self, u, params: LiftParams, residual_rows_only: bool = False) -> PointJacobians:
        """:class:`PointJacobians` at one time point (no time axis).  ``residual_rows_only``: only
        the rows the residuals and ``w_r`` depend on (the torques, ``w_r``) are computed, the others
        are zero (what :meth:`_point_hessian` needs)."""
        (human, Ah), (robot, Ar), (box, B), w = self._blocks(u, params)
        only = residual_rows_only
        n_th, n_tr = self.human.n_actuated, self.robot.n_actuated
        n_h, n_r, n_b = self.n_moved
        yh, (Jh_A, Jh_w) = _jacobian(human, Ah, w, rows=slice(0, n_th) if only else slice(None))
        yb, (Jb_B, Jb_w) = _jacobian(box, B, w, rows=slice(6, 12) if only else slice(None))
        yr, (Jr_A, Jr_wr) = _jacobian(robot, Ar, yb[6:], rows=slice(0, n_tr) if only else slice(None))
        Jwr_B, Jwr_w = Jb_B[6:], Jb_w[6:]  # ∂w_r / ∂(B, w)
        zeros = jnp.zeros
        J_A = jnp.concatenate(
            [_pad_agent(Jh_A, (0, n_r), (2,)), _pad_agent(Jr_A, (n_h, 0), (2,)), zeros((24, 3, self.n_agent))]
        )
        J_B = jnp.concatenate(
            [zeros((n_th + 3, 3, n_b)), jnp.einsum("rc,cda->rda", Jr_wr, Jwr_B), Jb_B, _box_selection(n_b)]
        )
        J_w = jnp.concatenate([Jh_w, Jr_wr @ Jwr_w, Jb_w, zeros((12, 6))])
        Y = jnp.concatenate([yh, yr, yb, B[0], B[1]])
        return PointJacobians(Y, J_A, J_B, J_w, Jr_wr)

    def _point_linearize(self, u, sqrt_weight, params: LiftParams):
        """``(r, c, g)`` at one time point, for each its Jacobian blocks (m, 3, 18), (m, 3, 6),
        (m, 6) w.r.t. the reduced inputs, and the :class:`PointJacobians` they came from."""
        point = self._point_jacobians(u, params)
        values = self._flat_outputs(point.Y, sqrt_weight, params)
        L = jax.jacfwd(self._flat_outputs)(point.Y, sqrt_weight, params)  # constant: the outputs are affine
        blocks = tuple(
            (
                jnp.einsum("my,yda->mda", Lk, point.J_A),
                jnp.einsum("my,yda->mda", Lk, point.J_B),
                Lk @ point.J_w,
            )
            for Lk in L
        )
        return values, blocks, point

    def _point_hessian(
        self,
        u,
        sqrt_weight,
        sigma,
        lam_eq,
        lam_in,
        params: LiftParams,
        point: PointJacobians | None = None,
        ineq_weight=None,
    ) -> _PointHessian:
        """Hessian of σ Σ r² + λ_eqᵀ c + λ_inᵀ g at one time point w.r.t. the reduced inputs:
        Gauss-Newton 2σ J_rᵀ J_r (exact: r is linear in Y, c and g are affine) plus Σ ȳᵢ ∇² Yᵢ
        with ȳ = ∂L/∂Y, block by block (the robot's through w_r by the chain rule).  ``point``:
        the :class:`PointJacobians` at ``u`` if known (default: computed, the rows it needs).
        ``ineq_weight``: (n_ineq_per_time,) d, to add J_gᵀ diag(d) J_g (None: nothing)."""
        if point is None:
            point = self._point_jacobians(u, params, residual_rows_only=True)
        Y, J_A, J_B, J_w, Jr_wr = point
        (_, Ah), (_, Ar), (box, B), w = self._blocks(u, params)
        (human_power, human_velocity), (robot_power, robot_velocity) = self._agent_powers(u, params)

        def lagrangian(Y):
            r, c, g = self._flat_outputs(Y, sqrt_weight, params)
            return sigma * jnp.sum(r**2) + lam_eq @ c + lam_in @ g

        ybar = jax.grad(lagrangian)(Y)
        # the Gauss-Newton part Σ cᵢ ∇yᵢ ∇yᵢᵀ over the rows y of the residuals (c = 2σ) and, if
        # weighted, of the inequalities (c = d)
        L_r, _, L_g = jax.jacfwd(self._flat_outputs)(Y, sqrt_weight, params)
        c = jnp.full(L_r.shape[0], 2.0 * sigma, Y.dtype)
        if ineq_weight is not None:
            L_r, c = jnp.concatenate([L_r, L_g]), jnp.concatenate([c, ineq_weight])
        R_A, R_B = jnp.einsum("my,yda->mda", L_r, J_A), jnp.einsum("my,yda->mda", L_r, J_B)
        R_w = L_r @ J_w
        cR_A, cR_B = c[:, None, None] * R_A, c[:, None, None] * R_B
        gn = _PointHessian(
            AA=jnp.einsum("mda,meb->daeb", cR_A, R_A),
            AB=jnp.einsum("mda,meb->daeb", cR_A, R_B),
            Aw=jnp.einsum("mda,mc->dac", cR_A, R_w),
            BB=jnp.einsum("mda,meb->daeb", cR_B, R_B),
            Bw=jnp.einsum("mda,mc->dac", cR_B, R_w),
            ww=(c[:, None] * R_w).T @ R_w,
        )

        ys = self.y_slices
        n_h, n_r, _ = self.n_moved
        human_rows = slice(0, ys["hand"].stop)
        robot_rows = slice(ys["tau_r"].start, ys["flange"].stop)
        box_rows = slice(ys["points"].start, ys["w_r"].stop)
        yh_bar, yr_bar, yb_bar = ybar[human_rows], ybar[robot_rows], ybar[box_rows]
        g_wr = yb_bar[6:] + Jr_wr.T @ yr_bar  # total ∂L/∂w_r: directly (the couples) and via the robot
        w_r = Y[ys["w_r"]]
        K_h, K_r = human_velocity(yh_bar), robot_velocity(yr_bar)
        hPP, hPw, hww = _block_hessian(lambda A, w: human_power(A, w, yh_bar), Ah, w, K_h)
        rPP, rPw, rww = _block_hessian(lambda A, w: robot_power(A, w, yr_bar), Ar, w_r, K_r)
        yb_total = jnp.concatenate([yb_bar[:6], g_wr])
        bPP, bPw, bww = _block_hessian(lambda B, w: yb_total @ box(B, w), B, w)

        # the robot's second-order part through w_r(B, w): [I, 0; 0, ∂w_r/∂(B, w)]ᵀ H_r [..]
        Jwr_B, Jwr_w = J_B[ys["w_r"]], J_w[ys["w_r"]]
        rwB = jnp.einsum("dac,ceb->daeb", rPw, Jwr_B)
        human_pad, robot_pad = (0, n_r), (n_h, 0)
        return _PointHessian(
            AA=gn.AA + _pad_agent(hPP, human_pad, (1, 3)) + _pad_agent(rPP, robot_pad, (1, 3)),
            AB=gn.AB + _pad_agent(rwB, robot_pad, (1,)),
            Aw=gn.Aw + _pad_agent(hPw, human_pad, (1,)) + _pad_agent(rPw @ Jwr_w, robot_pad, (1,)),
            BB=gn.BB + bPP + jnp.einsum("cda,cf,feb->daeb", Jwr_B, rww, Jwr_B),
            Bw=gn.Bw + bPw + jnp.einsum("cda,cf,fg->dag", Jwr_B, rww, Jwr_w),
            ww=gn.ww + hww + bww + Jwr_w.T @ rww @ Jwr_w,
        )

    def linearize(self, x, params: LiftParams):
        """Residuals, equalities, inequalities and their Jacobians at ``x``, by the chain rule:
        per time point, the Jacobians of the three blocks of :meth:`pointwise` (reverse mode,
        each w.r.t. its own inputs only), through the affine outputs, times the constant B-spline
        bases of :meth:`lift`.  Returns ``(r, c, g, J_r, J_c, J_g)`` in the layout of
        :meth:`evaluate`."""
        return self.linearize_with_jacobians(x, params)[0]

    def linearize_with_jacobians(self, x, params: LiftParams):
        """``(linearize(x, params), point_jacobians)``: the per-time-point
        :class:`PointJacobians` besides, which :meth:`lagrangian_hessian` at the same ``x`` takes
        instead of computing them again."""
        U = self.lift(x, params)
        sw = self._sqrt_weights(params)
        values, jacobians, points = jax.vmap(lambda u, s: self._point_linearize(u, s, params))(U, sw)
        Ba, Bb = self._bases(params)
        nt = self.config.n_time
        eye = jnp.eye(nt, dtype=U.dtype)

        def chain(J_A, J_B, J_w):
            m = J_A.shape[1]
            return jnp.concatenate(
                [
                    jnp.einsum("tmda,tdk->tmak", J_A, Ba).reshape(nt, m, -1),
                    jnp.einsum("tmda,tdk->tmak", J_B, Bb).reshape(nt, m, -1),
                    jnp.einsum("tmc,ts->tmsc", J_w * self.wrench_scale, eye).reshape(nt, m, -1),
                ],
                axis=2,
            ).reshape(nt * m, -1)

        (r, c, g), (J_r, J_c, J_g) = (v.ravel() for v in values), (chain(*J) for J in jacobians)
        c, J_c = self._eq_rows(c), self._eq_rows(J_c)
        rows = self.ineq_rows
        g_speed, J_speed = self._speed_linear(x, params)
        g, J_g = jnp.concatenate([g[rows], g_speed]), jnp.concatenate([J_g[rows], J_speed])
        return (r, c, g, J_r, J_c, J_g), points

    def lagrangian_hessian(
        self, x, sigma, lam_eq, lam_in, params: LiftParams, point_jacobians=None, ineq_weights=None
    ):
        """∇²ₓ [σ f + λ_eqᵀ c_eq + λ_inᵀ c_in] (n_x, n_x) by the same chain rule (``lift`` is
        linear, so only the per-time-point Hessians of :meth:`pointwise` enter).
        ``point_jacobians``: :meth:`linearize_with_jacobians`'s at this ``x``, if at hand (the
        same Hessian, ~20 % cheaper).  ``ineq_weights``: (n_ineq,) d ≥ 0, to add J_inᵀ diag(d)
        J_in — an interior-point Newton matrix's barrier term — per time point, before the chain
        rule (cheaper than the dense product)."""
        U = self.lift(x, params)
        nt = self.config.n_time

        def per_point(v):
            v = v[: self.n_point_ineq]  # the speed rows are linear: no second derivative
            return jnp.zeros(nt * self.n_ineq_per_time, v.dtype).at[self.ineq_rows].set(v).reshape(nt, -1)

        def per_point_eq(v):
            if self.eq_rows is None:
                return v.reshape(nt, -1)
            return jnp.zeros(nt * self.n_eq_per_time, v.dtype).at[self.eq_rows].set(v).reshape(nt, -1)

        weights = None if ineq_weights is None else per_point(ineq_weights)
        H = jax.vmap(
            lambda u, s, a, b, point, d: self._point_hessian(u, s, sigma, a, b, params, point, d)
        )(U, self._sqrt_weights(params), per_point_eq(lam_eq), per_point(lam_in), point_jacobians, weights)
        Ba, Bb = self._bases(params)
        na, nb = Ba.shape[2] * self.n_agent, Bb.shape[2] * self.box.n_free

        def two(B1, X, B2, n1, n2):
            return jnp.einsum("tdk,tdaeb,tel->akbl", B1, X, B2).reshape(n1, n2)

        def with_w(B1, X, n1):
            return jnp.einsum("tdk,tdac->aktc", B1, X * self.wrench_scale).reshape(n1, nt * 6)

        AA, AB, BB = two(Ba, H.AA, Ba, na, na), two(Ba, H.AB, Bb, na, nb), two(Bb, H.BB, Bb, nb, nb)
        Aw, Bw = with_w(Ba, H.Aw, na), with_w(Bb, H.Bw, nb)
        W = self.wrench_scale
        ww = jnp.einsum("tcd,ts->tcsd", H.ww * np.outer(W, W), jnp.eye(nt, dtype=U.dtype))
        ww = ww.reshape(nt * 6, nt * 6)
        H = jnp.block([[AA, AB, Aw], [AB.T, BB, Bw], [Aw.T, Bw.T, ww]])
        if ineq_weights is not None and self.n_speed:
            # the ± rows of a control point share its row of K: Jᵀ D J = Kᵀ diag(d⁺ + d⁻) K
            K = self._speed_jacobian(params)
            d_plus, d_minus = jnp.split(ineq_weights[self.n_point_ineq :], 2)
            H = H + K.T @ ((d_plus + d_minus)[:, None] * K)
        return H

