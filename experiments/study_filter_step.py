"""Study: an IPOPT-like filter interior-point step in place of the batched solver's AL loop.

The batched solver (:mod:`jaxlift.solvers.alm`) handles the equalities by an augmented
Lagrangian (λ updated between inner solves).  This study swaps its per-instance ``_solve`` for a
primal-dual interior point that takes Newton steps on the equalities too, as IPOPT does:

* KKT system ``[[W + δI, J_cᵀ], [J_c, −δ_c I]]`` with ``W = ∇²L + J_GᵀΣJ_G``, solved through
  ``M = W + δI + ρ̄ J_cᵀJ_c`` (Cholesky; a Cholesky of M proves the inertia IPOPT wants: W + δI
  positive definite on the null space of J_c) and the Schur complement ``J_c M⁻¹ J_cᵀ + δ_c I``;
  the ``ρ̄ J_cᵀJ_c`` term leaves the step unchanged when δ_c = 0 (it only shifts the multiplier).
  ``y`` (equality multipliers) takes the Newton step with the primal step size; least-squares
  start.  ``--dc``: δ_c (0: pure Newton; > 0: a stabilised/proximal AL step, penalty 1/δ_c).
* IPOPT's filter line search: θ = ‖c‖₁ + ‖G + s‖₁, φ = f − μ Σ log s, a filter of ``--filter``
  entries (reset when μ falls), the switching condition and Armijo near feasibility, up to
  ``--soc`` second-order corrections.
* ``--pf``: μ falls only when also max violation ≤ pf·μ; ``--reset``: a failed line search
  resets the filter instead of adding to it; ``--restoration``: a failed line search takes a
  minimum-norm step toward the linearised constraints (a one-step restoration); ``--z0``: start
  the inequality duals at this value (IPOPT's bound_mult_init_val) instead of μ/s.

Runs (outcome: docs/benchmarks.md, "Solver studies"; why not adopted: docs/design.md, "Solving lifts"):

    python experiments/study_filter_step.py paper --config default --dc 1e-2
    python experiments/study_filter_step.py batch --tasks 64 --soc 0    # small config, vs ALM

``paper`` prints the trace of the paper's task (``DEBUG``); ``batch`` solves bench_solve's
varied tasks on 2 CPU devices with the study step and with the shipped ALM (each compiled, then
timed), against IPOPT's objectives for the same tasks from
``experiments/results/solve_small_linesearch.json``.  Nothing here is used by jaxlift.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

if __name__ == "__main__":
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + " --xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false"
    )

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxlift.solvers import alm, batch  # noqa: E402
from jaxlift.solvers.alm import State, _violation, _with_bounds  # noqa: E402
from jaxlift.solvers.nlp import Status  # noqa: E402
from jaxlift.solvers.nlp import hessian as _hessian  # noqa: E402
from jaxlift.solvers.nlp import values as _values  # noqa: E402

CONVERGED, ITERATION_LIMIT = int(Status.CONVERGED), int(Status.ITERATION_LIMIT)
NON_FINITE, RUNNING = int(Status.NON_FINITE), int(Status.RUNNING)

# the study's knobs (set from the command line)
RHO = 100.0  # ρ̄ of M
FILTER = 64  # filter entries
MAX_SOC = 2  # second-order corrections per iteration
DC = 0.0  # δ_c
PF = 0.0  # μ falls only when the violation ≤ PF·μ (0: IPOPT's rule alone)
RESET = False
Z0 = 0.0
RESTORATION = False
ZETA = 0.0
DEBUG = False  # print the study step's trace (``paper``)


def _regularized_cholesky(W, delta_last, tries: int = 16):
    """The inertia correction this study was measured with (the solver's before b6b4e16):
    ``(δ, L)`` for the smallest δ tried — δ_last / 4 (0 below 1e-8), then ×10 (at least 1e-8) —
    that makes ``W + δ I`` positive definite, and its lower Cholesky factor (NaN if none did)."""
    eye = jnp.eye(W.shape[0], dtype=W.dtype)

    def not_definite(carry):
        _, L, k = carry
        return ~jnp.all(jnp.isfinite(L)) & (k < tries)

    def grow(carry):
        delta, _, k = carry
        delta = jnp.where(k == 0, delta, jnp.maximum(1e-8, 10.0 * delta))
        return delta, jnp.linalg.cholesky(W + delta * eye), k + 1

    delta0 = jnp.where(delta_last / 4.0 < 1e-8, 0.0, delta_last / 4.0)
    delta, L, _ = jax.lax.while_loop(not_definite, grow, (delta0, jnp.full_like(W, jnp.nan), 0))
    return delta, L


def _solve_ipm(functions, x0, params, lo, hi, settings, duals):
    n = x0.shape[0]
    eye = jnp.eye(n, dtype=x0.dtype)
    bounds, structured_first_order = _with_bounds(functions, params, lo, hi)

    def first_order(x):  # this study's arithmetic: J_G dense
        f, grad, c, G, Jc, JG, _ = structured_first_order(x)
        return f, grad, c, G, Jc, JG.dense()

    def kkt(grad, c, G, Jc, JG, y, z, s, mus):
        dual = grad + Jc.T @ y + JG.T @ z
        scale = jnp.maximum(100.0, (jnp.sum(jnp.abs(y)) + jnp.sum(jnp.abs(z))) / (y.size + z.size)) / 100.0
        scale_c = jnp.maximum(100.0, jnp.mean(jnp.abs(z))) / 100.0
        base = jnp.maximum(
            jnp.max(jnp.abs(dual)) / scale, jnp.maximum(jnp.max(jnp.abs(c)), jnp.max(jnp.abs(G + s)))
        )
        return [jnp.maximum(base, jnp.max(jnp.abs(s * z - mu)) / scale_c) for mu in mus]

    def values(x, s):
        f, c, g = _values(functions, x, params)
        G = jnp.concatenate([g, bounds(x)])
        return f, c, G + s

    def step(carry):
        state, first, filt = carry
        theta_F, phi_F, n_filter = filt
        f, grad, c, G, Jc, JG = first
        x, s, z, y = state.x, state.s, state.z, state.lam
        mu = state.barrier
        m_g = G.shape[0] - 2 * n
        H = _hessian(functions, x, y, z[:m_g], params)
        sigma = z / s
        W = H + (JG.T * sigma) @ JG
        M = W + RHO * Jc.T @ Jc
        r_d = grad + Jc.T @ y + JG.T @ z
        r_g = G + s
        r_s = s * z - mu

        delta, L = _regularized_cholesky(M, state.regularization, tries=30)
        V = jax.scipy.linalg.solve_triangular(L, Jc.T, lower=True)  # (n, m_eq)
        S = V.T @ V
        m_eq = S.shape[0]
        eye_m = jnp.eye(m_eq, dtype=x.dtype)

        def not_def_s(carry):
            _, Ls, k = carry
            return ~jnp.all(jnp.isfinite(Ls)) & (k < 30)

        def grow_s(carry):
            dc, _, k = carry
            dc = jnp.where(
                k == 0,
                DC,
                jnp.where(
                    dc == 0.0, 1e-8 * jnp.maximum(mu, 1e-12) ** 0.25 * jnp.trace(S) / m_eq + 1e-300, 10.0 * dc
                ),
            )
            return dc, jnp.linalg.cholesky(S + dc * eye_m), k + 1

        delta_c, Ls, _ = jax.lax.while_loop(
            not_def_s, grow_s, (jnp.asarray(0.0, x.dtype), jnp.full_like(S, jnp.nan), 0)
        )

        def direction(c_rhs, rg_rhs):
            rhs = -r_d - JG.T @ ((z * rg_rhs - r_s) / s) - RHO * Jc.T @ c_rhs
            u = jax.scipy.linalg.solve_triangular(L, rhs, lower=True)
            dy = jax.scipy.linalg.cho_solve((Ls, True), V.T @ u + c_rhs)
            dx = jax.scipy.linalg.solve_triangular(L.T, u - V @ dy, lower=False)
            ds = -rg_rhs - JG @ dx
            dz = sigma * (JG @ dx) + (z * rg_rhs - r_s) / s
            return dx, dy, ds, dz

        dx, dy, ds, dz = direction(c, r_g)
        tau = jnp.maximum(settings.boundary_fraction, 1.0 - mu)

        def max_step(v, dv):
            ratio = jnp.where(dv < 0.0, -tau * v / jnp.where(dv < 0.0, dv, -1.0), jnp.inf)
            return jnp.minimum(1.0, jnp.min(ratio))

        alpha_p = max_step(s, ds)
        alpha_d = max_step(z, dz)

        theta0 = jnp.sum(jnp.abs(c)) + jnp.sum(jnp.abs(r_g))
        phi0 = f - mu * jnp.sum(jnp.log(s))
        slope = grad @ dx - mu * jnp.sum(ds / s)
        theta_max = 1e4 * jnp.maximum(1.0, state.theta_init)
        theta_min = 1e-4 * jnp.maximum(1.0, state.theta_init)
        valid = jnp.arange(FILTER) < n_filter

        def measure(xt, st):
            ft, ct, rgt = values(xt, st)
            return jnp.sum(jnp.abs(ct)) + jnp.sum(jnp.abs(rgt)), ft - mu * jnp.sum(jnp.log(st)), ct, rgt

        def accepted(alpha, theta, phi):
            in_filter = jnp.any(valid & (theta >= theta_F) & (phi >= phi_F))
            switching = (slope < 0.0) & (alpha * (-slope) ** 2.3 > theta0**1.1)
            f_type = switching & (theta0 <= theta_min)
            armijo = phi <= phi0 + 1e-4 * alpha * slope
            sufficient = (theta <= (1.0 - 1e-5) * theta0) | (phi <= phi0 - 1e-8 * theta0)
            ok = jnp.where(f_type, armijo, sufficient) & ~in_filter & (theta <= theta_max)
            return ok & jnp.isfinite(theta) & jnp.isfinite(phi), f_type

        # first trial
        x1, s1 = x + alpha_p * dx, s + alpha_p * ds
        th1, ph1, c1, rg1 = measure(x1, s1)
        ok1, ftype1 = accepted(alpha_p, th1, ph1)

        # second-order corrections (IPOPT's, up to MAX_SOC)
        def soc(_):
            def body(carry):
                k, ok, ft, xt, st, tht, ct, rgt, c_soc, rg_soc, a_prev, dys, dzs, ads, cont = carry
                c_soc = a_prev * c_soc + ct
                rg_soc = a_prev * rg_soc + rgt
                dxs, dys, dss, dzs = direction(c_soc, rg_soc)
                a_s = max_step(s, dss)
                xn, sn = x + a_s * dxs, s + a_s * dss
                th, ph, cn, rgn = measure(xn, sn)
                okn, ftn = accepted(alpha_p, th, ph)
                return (
                    k + 1,
                    okn,
                    ftn,
                    xn,
                    sn,
                    th,
                    cn,
                    rgn,
                    c_soc,
                    rg_soc,
                    a_s,
                    dys,
                    dzs,
                    max_step(z, dzs),
                    th <= 0.99 * tht,
                )

            init = (0, False, False, x1, s1, th1, c1, rg1, c, r_g, alpha_p, dy, dz, alpha_d, True)
            out = jax.lax.while_loop(lambda cr: (cr[0] < MAX_SOC) & ~cr[1] & cr[-1], body, init)
            k, ok, ft, xt, st, tht, ct, rgt, c_soc, rg_soc, a_s, dys, dzs, ads, cont = out
            return ok, ft, xt, st, a_s * dys, ads * dzs

        use_soc = ~ok1 & (th1 >= theta0) & (MAX_SOC > 0)
        soc_ok, soc_ftype, xs_, ss_, dy_soc, dz_soc = jax.lax.cond(
            use_soc, soc, lambda _: (False, False, x1, s1, dy, dz), None
        )
        soc_ok = use_soc & soc_ok

        # backtracking from alpha_p / 2
        def search(carry):
            k, _, _, alpha = carry
            alpha = alpha * 0.5
            th, ph, _, _ = measure(x + alpha * dx, s + alpha * ds)
            ok, ft = accepted(alpha, th, ph)
            return k + 1, ok, ft, alpha

        skip = ok1 | soc_ok
        k_ls, ok_ls, ft_ls, alpha_ls = jax.lax.while_loop(
            lambda cr: ~cr[1] & (cr[0] < settings.line_search_steps) & ~skip,
            search,
            (0, False, False, alpha_p),
        )
        alpha = jnp.where(ok1, alpha_p, alpha_ls)
        found = ok1 | soc_ok | ok_ls
        ftype = jnp.where(ok1, ftype1, jnp.where(soc_ok, soc_ftype, ft_ls))
        x_new = jnp.where(soc_ok, xs_, x + alpha * dx)
        s_new = jnp.where(soc_ok, ss_, s + alpha * ds)
        y_new = jnp.where(soc_ok, y + dy_soc, y + alpha * dy)
        z_new = jnp.where(soc_ok, z + dz_soc, z + alpha_d * dz)

        def restoration(_):
            zeta = jnp.maximum(ZETA, jnp.sqrt(mu)) if ZETA >= 0 else jnp.sqrt(mu)
            MR = zeta * eye + (JG.T * sigma) @ JG + RHO * Jc.T @ Jc
            LR = jnp.linalg.cholesky(MR)
            VR = jax.scipy.linalg.solve_triangular(LR, Jc.T, lower=True)
            SR = VR.T @ VR + jnp.maximum(DC, 1e-10) * eye_m
            LsR = jnp.linalg.cholesky(SR)
            rhs = -JG.T @ ((z * r_g - r_s) / s) - RHO * Jc.T @ c
            u = jax.scipy.linalg.solve_triangular(LR, rhs, lower=True)
            dyR = jax.scipy.linalg.cho_solve((LsR, True), VR.T @ u + c)
            dxR = jax.scipy.linalg.solve_triangular(LR.T, u - VR @ dyR, lower=False)
            dsR = -r_g - JG @ dxR
            dzR = sigma * (JG @ dxR) + (z * r_g - r_s) / s
            aR = max_step(s, dsR)

            def body(cr):
                k, ok, a = cr
                a = jnp.where(k == 0, a, 0.5 * a)
                th, ph, _, _ = measure(x + a * dxR, s + a * dsR)
                return k + 1, (th <= (1.0 - 1e-4 * a) * theta0) & jnp.isfinite(ph), a

            k, okR, aR = jax.lax.while_loop(lambda cr: ~cr[1] & (cr[0] < 20), body, (0, False, aR))
            return x + aR * dxR, s + aR * dsR, z + max_step(z, dzR) * dzR, okR

        if RESTORATION:
            xR, sR, zR, okR = jax.lax.cond(~found, restoration, lambda _: (x_new, s_new, z_new, True), None)
            x_new = jnp.where(found, x_new, xR)
            s_new = jnp.where(found, s_new, sR)
            z_new = jnp.where(found, z_new, zR)
            y_new = jnp.where(found, y_new, y)

        # add to the filter when the step was not an Armijo (f-type) step, or none was found
        add = (~ftype | ~found) if not RESET else (~ftype & found)
        slot = n_filter % FILTER
        theta_F = jnp.where(add, theta_F.at[slot].set((1.0 - 1e-5) * theta0), theta_F)
        phi_F = jnp.where(add, phi_F.at[slot].set(phi0 - 1e-8 * theta0), phi_F)
        n_filter = n_filter + add
        if RESET:
            n_filter = jnp.where(found, n_filter, 0)

        first_new = first_order(x_new)
        f_n, grad_n, c_n, G_n, Jc_n, JG_n = first_new
        s_new = jnp.maximum(s_new, jnp.maximum(-G_n, 1e-14))
        z_new = jnp.clip(z_new, mu / (1e10 * s_new), 1e10 * mu / s_new)

        error_mu, error_0 = kkt(grad_n, c_n, G_n, Jc_n, JG_n, y_new, z_new, s_new, (mu, 0.0))
        violation = _violation(c_n, G_n)
        iterations = state.iterations + 1
        barrier_done = (error_mu <= settings.barrier_kappa * mu) & ((PF == 0.0) | (violation <= PF * mu))
        mu_next = jnp.maximum(
            settings.barrier_min, jnp.minimum(settings.barrier_factor * mu, mu**settings.barrier_power)
        )
        mu = jnp.where(barrier_done, mu_next, mu)
        n_filter = jnp.where(barrier_done, 0, n_filter)

        finite = jnp.isfinite(f_n) & jnp.all(jnp.isfinite(x_new)) & jnp.isfinite(violation)
        feasible = violation <= settings.tol_violation
        acceptable = jnp.where(feasible & (error_0 <= settings.tol_acceptable), state.acceptable_count + 1, 0)
        converged = feasible & (
            (error_0 <= settings.tol_stationarity) | (acceptable >= settings.acceptable_iterations)
        )
        status = jnp.where(
            ~finite,
            NON_FINITE,
            jnp.where(
                converged,
                CONVERGED,
                jnp.where(iterations >= settings.max_iterations, ITERATION_LIMIT, RUNNING),
            ),
        )
        if DEBUG:
            jax.debug.print(
                "it {i} f {f:.6f} viol {v:.2e} kkt_mu {e:.2e} kkt {k:.2e} mu {m:.1e} th {th:.2e} "
                "a {a:.2e} ad {ad:.2e} soc {so} found {fo} ft {ft} d {d:.1e} dc {dc:.1e} |y| {yy:.1e}",
                i=iterations,
                f=f_n,
                v=violation,
                e=error_mu,
                k=error_0,
                m=mu,
                th=theta0,
                a=jnp.where(soc_ok, -1.0, alpha),
                ad=alpha_d,
                so=soc_ok,
                fo=found,
                ft=ftype,
                d=delta,
                dc=delta_c,
                yy=jnp.max(jnp.abs(y_new)),
            )
        new_state = state._replace(
            x=x_new,
            lam=y_new,
            z=z_new,
            s=s_new,
            barrier=mu,
            objective=f_n,
            violation=violation,
            kkt_error=error_0,
            iterations=iterations,
            status=status,
            regularization=delta,
            acceptable_count=acceptable,
        )
        return new_state, first_new, (theta_F, phi_F, n_filter)

    first0 = first_order(x0)
    f0, grad0, c0, G0, Jc0, JG0 = first0
    mu0 = jnp.asarray(settings.barrier_init, x0.dtype)
    s0 = jnp.maximum(-G0, 1e-2)
    z0 = mu0 / s0 if Z0 == 0.0 else jnp.full_like(s0, Z0)
    # least-squares equality multipliers
    A = Jc0 @ Jc0.T + 1e-8 * jnp.eye(c0.shape[0])
    y0 = -jnp.linalg.solve(A, Jc0 @ (grad0 + JG0.T @ z0))
    y0 = jnp.where(jnp.max(jnp.abs(y0)) > 1e3, 0.0, y0)
    finite0 = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(a)) for a in first0])) & jnp.all(jnp.isfinite(x0))
    initial = State(
        x=x0,
        lam=y0,
        z=z0,
        s=s0,
        penalty=jnp.zeros((), x0.dtype),
        barrier=mu0,
        objective=f0,
        violation=_violation(c0, G0),
        kkt_error=jnp.asarray(jnp.inf, x0.dtype),
        outer=jnp.asarray(0),
        iterations=jnp.asarray(0),
        status=jnp.where(finite0, RUNNING, NON_FINITE),
        eq_violation_last=jnp.asarray(jnp.inf, x0.dtype),
        regularization=jnp.asarray(0.0, x0.dtype),
        theta_init=jnp.sum(jnp.abs(c0)) + jnp.sum(jnp.abs(G0 + s0)),
        acceptable_count=jnp.asarray(0),
        halvings=jnp.asarray(0),
    )
    filt = (jnp.zeros(FILTER, x0.dtype), jnp.zeros(FILTER, x0.dtype), jnp.asarray(0))
    state, _, _ = jax.lax.while_loop(lambda carry: carry[0].status == RUNNING, step, (initial, first0, filt))
    return state


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["paper", "batch"])
    parser.add_argument("--config", choices=["small", "default"], default="small")
    parser.add_argument("--tasks", type=int, default=64)
    parser.add_argument("--rho", type=float, default=RHO)
    parser.add_argument("--filter", type=int, default=FILTER)
    parser.add_argument("--soc", type=int, default=MAX_SOC)
    parser.add_argument("--dc", type=float, default=DC)
    parser.add_argument("--pf", type=float, default=PF)
    parser.add_argument("--reset", action="store_true")
    parser.add_argument("--z0", type=float, default=Z0)
    parser.add_argument("--restoration", action="store_true")
    args = parser.parse_args()
    module = sys.modules[__name__]
    for name, value in (
        ("RHO", args.rho),
        ("FILTER", args.filter),
        ("MAX_SOC", args.soc),
        ("DC", args.dc),
        ("PF", args.pf),
        ("RESET", args.reset),
        ("Z0", args.z0),
        ("RESTORATION", args.restoration),
    ):
        setattr(module, name, value)

    from jaxlift import lift
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import enable_compilation_cache
    from jaxlift.task import paper_task

    enable_compilation_cache()
    config = ProblemConfig() if args.config == "default" else ProblemConfig(n_ctrl=6, n_time=5)
    shipped = alm._solve
    if args.what == "paper":
        global DEBUG
        DEBUG = True
        alm._solve = _solve_ipm
        r = lift.solve_tasks([paper_task()], config)[0]
        print(
            f"{r.status}: objective {r.objective:.6f}, violation {r.max_violation:.1e}, "
            f"{r.iterations} iterations, "
            f"solve {r.solve_time_s:.1f} s, compile {r.compile_time_s:.1f} s"
        )
        return 0

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_solve import varied_tasks

    tasks = varied_tasks(args.tasks)
    results = json.loads((Path(__file__).parent / "results" / "solve_small_linesearch.json").read_text())
    ipopt = np.array([row for row in results["rows"] if row["solver"] == "ipopt"][0]["objective"])[
        : len(tasks)
    ]
    for name, solve in (("filter step", _solve_ipm), ("alm (shipped)", shipped)):
        alm._solve = solve
        lift._COMPILED.clear()
        batch._EXECUTABLES.clear()
        lift.solve_tasks(tasks, config)  # compile
        t0 = time.perf_counter()
        res = lift.solve_tasks(tasks, config)
        wall = time.perf_counter() - t0
        its = np.array([r.iterations for r in res])
        ratio = np.array([r.objective for r in res]) / ipopt
        print(
            f"{name}: {wall:.1f} s, {len(tasks) / wall:.3f} lifts/s, "
            f"converged {sum(r.converged for r in res)}"
            f"/{len(tasks)}, iterations median {np.median(its)} sum {its.sum()}, ms per iteration per device "
            f"{2000 * wall / its.sum():.1f}; objective / IPOPT median {np.median(ratio):.4f} range "
            f"{ratio.min():.4f}-{ratio.max():.4f}, within 1 %: {(np.abs(ratio - 1) < 0.01).sum()}; "
            f"max violation {max(r.max_violation for r in res):.1e}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
