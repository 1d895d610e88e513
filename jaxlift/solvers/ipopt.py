"""A reference solver: the same NLP handed to IPOPT (``cyipopt``) with exact JAX derivatives.

Solves an :class:`~jaxlift.solvers.nlp.NLP`, ``min f(x)  s.t.  c_eq(x) = 0,  c_in(x) <= 0,  lo
<= x <= hi``, for one instance on the CPU, one at a time — a check on :mod:`jaxlift.solvers.alm`,
not a batched solver — and returns the common :class:`~jaxlift.solvers.nlp.Solution`.  The
objective, its gradient, the constraints ``c = [c_eq, c_in]`` (m,), their Jacobian (m, n) and the
Lagrangian's Hessian (lower triangle) are jitted once per NLP object with the instance's params
as arguments, so instances of one problem share the compiled functions.

IPOPT is given the nonzero pattern of the Jacobian and of the Hessian (``structure="sparse"``,
the default), as a user of IPOPT (or CasADi) would: its sparse linear solver then factors only
the nonzeros of the KKT matrix.  The pattern is found numerically, per solve: the entries that
are nonzero at the start or at either of two random points near it (the NLP's functions are
analytic in x, so an entry that vanishes there vanishes everywhere), with the Hessian's diagonal
always in.  ``structure="dense"`` hands IPOPT every entry instead.
On the lifting NLP's paper configuration (8 / 11, before the speed rows) 17 % of the Jacobian's
entries and 41 % of the Hessian's lower triangle are nonzero, and IPOPT runs 2-3× faster with
the pattern: its sparse factorisation then skips the zeros.

Needs the optional dependency ``cyipopt`` (``pip install jaxlift[ipopt]``).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.errors import JaxliftError
from jaxlift.solvers.nlp import NLP, NO_BOUND, Solution, Status, bound_rows_np, sizes, values


def require_cyipopt(message: str) -> None:
    """Raise :class:`~jaxlift.errors.JaxliftError` with ``message`` (one line) when cyipopt, the
    ``ipopt`` extra, is not installed."""
    try:
        import cyipopt  # noqa: F401
    except ImportError:
        raise JaxliftError(message) from None


_NO_CONSTRAINT_BOUND = 1e20  # IPOPT's "no bound" on the constraints' lower side (nlp_lower_bound_inf)
STATUS = {
    0: Status.CONVERGED,
    1: Status.ACCEPTABLE,
    -1: Status.ITERATION_LIMIT,
    2: Status.INFEASIBLE,
    -4: Status.TIME_LIMIT,
    -5: Status.TIME_LIMIT,
}
"""IPOPT's exit codes as :class:`~jaxlift.solvers.nlp.Status` (any other: ``Status.FAILED``)."""
_CACHE: dict = {}


class IpoptStats(NamedTuple):
    """IPOPT's own part of a :class:`~jaxlift.solvers.nlp.Solution` (its ``state``).

    solve_time_s, compile_time_s: wall-clock seconds of the IPOPT run (finding the sparsity
    pattern included) and of jitting and warming up the derivatives (0 when they came from the
    cache).  callback_time_s: the part of ``solve_time_s`` spent in the callbacks IPOPT calls
    (the JAX functions and the copies to NumPy; the rest is IPOPT's own work and finding the
    pattern).  code, message: IPOPT's exit status and its message.  multipliers: (m,) IPOPT's
    multipliers of ``c = [c_eq, c_in]`` (``∇f + Jᵀ λ − z_L + z_U = 0``); bound_multipliers:
    (z_L, z_U), (n,) each.
    """

    solve_time_s: float
    compile_time_s: float
    callback_time_s: float
    code: int
    message: str
    multipliers: np.ndarray
    bound_multipliers: tuple[np.ndarray, np.ndarray]


def status_label(solution: Solution) -> str:
    """The text of an IPOPT solution's status: ``"converged"``, ``"acceptable"``,
    ``"iteration_limit"``, ``"infeasible"``, ``"time_limit"`` or ``"failed: <IPOPT's message>"``."""
    status = Status(int(solution.status))
    return f"failed: {solution.state.message}" if status == Status.FAILED else status.label


def _compiled(nlp: NLP, hessian: bool, n: int, m_eq: int):
    """The jitted functions of ``(x, params)`` for ``nlp`` (n variables, m_eq equalities), built
    once."""
    key = (nlp, hessian, n, m_eq)
    if key in _CACHE:
        return _CACHE[key], False
    rows, cols = np.tril_indices(n)

    def f(x, p):
        return nlp.objective(x, p)

    def c(x, p):
        _, eq, ineq = values(nlp, x, p)
        return jnp.concatenate([eq, ineq])

    fns = {"f": jax.jit(f), "grad": jax.jit(jax.grad(f)), "c": jax.jit(c)}
    if nlp.linearize is not None:  # the chain-rule Jacobian (jacfwd through x is ~5x slower)

        def jac(x, p):
            _, _, _, _, Jc, Jg = nlp.linearize(x, p)
            return jnp.concatenate([Jc, Jg])

        fns["jac"] = jax.jit(jac)
    else:
        fns["jac"] = jax.jit(jax.jacfwd(c))
    if hessian:
        if nlp.lagrangian_hessian is not None:

            def hess(x, lam, sigma, p):
                return nlp.lagrangian_hessian(x, sigma, lam[:m_eq], lam[m_eq:], p)[rows, cols]

        else:

            def lagrangian(x, lam, sigma, p):
                return sigma * f(x, p) + lam @ c(x, p)

            def hess(x, lam, sigma, p):
                return jax.hessian(lagrangian)(x, lam, sigma, p)[rows, cols]

        fns["hess"] = jax.jit(hess)
        fns["hess_rows"], fns["hess_cols"] = rows, cols
    _CACHE[key] = fns
    return fns, True


def _sparsity(fns, params, x0, m: int, exact: bool, seed: int = 0):
    """``(jac_rows, jac_cols, hess_index)``: the entries of the Jacobian (m, n) that are nonzero at
    ``x0`` or at either of two random points near it, and the positions within the Hessian's lower
    triangle (``fns["hess_rows"]``, ``fns["hess_cols"]``) of those that are (random multipliers;
    the diagonal always in; None when not ``exact``).  Every entry where an evaluation is not
    finite."""
    rng = np.random.default_rng(seed)
    n = x0.shape[0]
    points = [x0] + [x0 + 0.1 * (1.0 + np.abs(x0)) * rng.standard_normal(n) for _ in range(2)]
    jac = [np.asarray(fns["jac"](x, params)) for x in points]
    hess = [np.asarray(fns["hess"](x, rng.standard_normal(m), 1.0, params)) for x in points] if exact else []
    if not all(np.all(np.isfinite(a)) for a in jac + hess):
        return _dense_pattern(fns, n, m, exact)
    jac_rows, jac_cols = np.nonzero(np.any([a != 0.0 for a in jac], axis=0))
    if not exact:
        return jac_rows, jac_cols, None
    keep = np.any([a != 0.0 for a in hess], axis=0) | (fns["hess_rows"] == fns["hess_cols"])
    return jac_rows, jac_cols, np.flatnonzero(keep)


def _dense_pattern(fns, n: int, m: int, exact: bool):
    """:func:`_sparsity`'s result with every entry (the Jacobian row-major)."""
    jac_rows, jac_cols = (a.ravel() for a in np.indices((m, n)))
    return jac_rows, jac_cols, np.arange(fns["hess_rows"].size) if exact else None


class _Nlp:
    """The callbacks ``cyipopt.Problem`` calls, all returning float64 NumPy arrays; ``pattern``:
    :func:`_sparsity`'s (the entries of the Jacobian and of the Hessian IPOPT is given);
    ``callback_s``: the seconds spent in them so far."""

    def __init__(self, fns, params, pattern):
        self.fns, self.params, self.iterations, self.callback_s = fns, params, 0, 0.0
        self.jac_rows, self.jac_cols, self.hess_index = pattern

    def _call(self, name, *args):
        """``fns[name](*args, params)`` as a float64 NumPy array, its time counted."""
        t0 = time.perf_counter()
        out = np.asarray(self.fns[name](*args, self.params), dtype=np.float64)
        self.callback_s += time.perf_counter() - t0
        return out

    def objective(self, x):
        return float(self._call("f", x))

    def gradient(self, x):
        return self._call("grad", x)

    def constraints(self, x):
        return self._call("c", x)

    def jacobianstructure(self):
        return self.jac_rows, self.jac_cols

    def jacobian(self, x):
        return self._call("jac", x)[self.jac_rows, self.jac_cols]

    def intermediate(self, alg_mod, iter_count, *args):
        self.iterations = int(iter_count)
        return True


class _NlpExact(_Nlp):
    """:class:`_Nlp` with the Lagrangian's Hessian (cyipopt uses L-BFGS when these are absent)."""

    def hessianstructure(self):
        return self.fns["hess_rows"][self.hess_index], self.fns["hess_cols"][self.hess_index]

    def hessian(self, x, lam, obj_factor):
        return self._call("hess", x, lam, obj_factor)[self.hess_index]


def solve_ipopt(
    nlp: NLP,
    params,
    x0,
    lo,
    hi,
    *,
    tol: float = 1e-8,
    constr_viol_tol: float = 1e-6,
    max_iter: int = 3000,
    hessian: str = "exact",
    print_level: int = 0,
    scaling: str = "none",
    structure: str = "sparse",
    options: dict | None = None,
) -> Solution:
    """Solve one instance of ``nlp`` with IPOPT; returns the :class:`~jaxlift.solvers.nlp.Solution`
    (NumPy; ``lam`` IPOPT's equality multipliers, penalty 0; ``z`` those of ``G = [g, lo − x, x −
    hi]``, 0 on a missing bound, and ``s = max(−G, 0)``; ``state`` its :class:`IpoptStats`).

    Args:
        params: the instance's params (unbatched), handed to ``nlp``'s functions.  x0: (n,)
            start.  lo, hi: (n,) the bounds (beyond ±``NO_BOUND``: none).
        tol, constr_viol_tol, max_iter, print_level: IPOPT's options of those names.
        hessian: ``"exact"`` (JAX Hessian of the Lagrangian) or ``"limited-memory"`` (L-BFGS).
        scaling: IPOPT's ``nlp_scaling_method`` (``"none"``: the problem is already scaled, or
            ``"gradient-based"``).
        structure: ``"sparse"`` (default: IPOPT is given the nonzero pattern of the Jacobian and
            the Hessian, found at ``x0`` and two random points near it: module docstring) or
            ``"dense"`` (every entry).
        options: further IPOPT options, e.g. ``{"max_wall_time": 60.0}`` (IPOPT's option types
            are strict: reals as floats).
    """
    import cyipopt

    if hessian not in ("exact", "limited-memory"):
        raise JaxliftError(f"hessian must be 'exact' or 'limited-memory', got {hessian!r}")
    if structure not in ("sparse", "dense"):
        raise JaxliftError(f"structure must be 'sparse' or 'dense', got {structure!r}")
    exact = hessian == "exact"
    x0 = np.asarray(x0, dtype=np.float64)
    n = x0.shape[0]
    m_eq, m_in = sizes(nlp, x0, params)
    m = m_eq + m_in
    fns, fresh = _compiled(nlp, exact, n, m_eq)
    t0 = time.perf_counter()
    warm = [fns["f"](x0, params), fns["grad"](x0, params), fns["c"](x0, params), fns["jac"](x0, params)]
    if exact:
        warm.append(fns["hess"](x0, np.zeros(m), 1.0, params))
    jax.block_until_ready(warm)
    compile_time = time.perf_counter() - t0 if fresh else 0.0

    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    cl = np.concatenate([np.zeros(m_eq), np.full(m_in, -_NO_CONSTRAINT_BOUND)])
    cu = np.zeros(m)
    t0 = time.perf_counter()  # the solve's time includes finding the pattern
    if structure == "sparse":
        pattern = _sparsity(fns, params, x0, m, exact)
    else:
        pattern = _dense_pattern(fns, n, m, exact)
    nlp_callbacks = (_NlpExact if exact else _Nlp)(fns, params, pattern)
    solver = cyipopt.Problem(n=n, m=m, problem_obj=nlp_callbacks, lb=lo, ub=hi, cl=cl, cu=cu)
    settings = {
        "sb": "yes",
        "tol": float(tol),
        "constr_viol_tol": float(constr_viol_tol),
        "max_iter": int(max_iter),
        "print_level": int(print_level),
        "mu_strategy": "adaptive",
        "nlp_scaling_method": scaling,
        "hessian_approximation": hessian,
        **(options or {}),
    }
    for name, value in settings.items():
        solver.add_option(name, value)
    x, info = solver.solve(np.clip(x0, lo, hi))
    solve_time = time.perf_counter() - t0

    c = np.asarray(fns["c"](x, params))
    violation = max(
        float(np.max(np.abs(c[:m_eq]), initial=0.0)),
        float(np.max(c[m_eq:], initial=0.0)),
        0.0,
        float(np.max(np.maximum(lo - x, x - hi))),
    )
    code = int(info["status"])
    message = info["status_msg"]
    message = message.decode() if isinstance(message, bytes) else str(message)
    multipliers = np.asarray(info["mult_g"])
    z_lo, z_hi = np.asarray(info["mult_x_L"]), np.asarray(info["mult_x_U"])
    has_lo, has_hi = lo > -NO_BOUND, hi < NO_BOUND
    G = np.concatenate([c[m_eq:], bound_rows_np(x, lo, hi)])
    stats = IpoptStats(
        solve_time_s=solve_time,
        compile_time_s=compile_time,
        callback_time_s=nlp_callbacks.callback_s,
        code=code,
        message=message,
        multipliers=multipliers,
        bound_multipliers=(z_lo, z_hi),
    )
    return Solution(
        x=np.asarray(x),
        objective=np.asarray(float(fns["f"](x, params))),
        violation=np.asarray(violation),
        iterations=np.asarray(nlp_callbacks.iterations),
        status=np.asarray(int(STATUS.get(code, Status.FAILED))),
        lam=multipliers[:m_eq],
        z=np.concatenate([multipliers[m_eq:], np.where(has_lo, z_lo, 0.0), np.where(has_hi, z_hi, 0.0)]),
        s=np.maximum(-G, 0.0),
        penalty=np.asarray(0.0),
        barrier=np.asarray(0.0),
        state=stats,
    )
