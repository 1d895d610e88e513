"""Curvature of the batched solver's inner problems on the paper's task (default configuration).

For each iteration count k given, solves the paper's task with ``max_iterations=k`` and, at the
state it stops in, prints the smallest eigenvalues of the solver's Newton matrix ``∇²L +
J_Gᵀ diag(z/s) J_G + ρ J̃_cᵀ J̃_c`` (J̃_c = L⁻¹ J_c, the equality preconditioner refactored at the
iterate) and of the reduced Hessian ``Zᵀ(∇²L + J_Gᵀ diag(z/s) J_G)Z`` on the null space of J_c —
the matrix IPOPT's inertia test looks at — and the former with larger penalties; then how the
reduced Hessian's eigenvectors of those eigenvalues split over the variable blocks (human, robot
and box control points, wrenches: shares of the squared norm).

    python experiments/study_curvature.py 120 300

(Why it matters: docs/design.md, "Solving lifts"; figures: docs/benchmarks.md, "Solver studies".)
"""

from __future__ import annotations

import argparse

from jaxlift.runtime import start_cpu_backend, xla_cpu_flags

xla_cpu_flags()  # as the CLI
start_cpu_backend()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxlift.problem import LiftProblem, ProblemConfig, make_params  # noqa: E402
from jaxlift.solvers import alm  # noqa: E402
from jaxlift.solvers.nlp import hessian  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402


def smallest(A, count: int) -> str:
    """The ``count`` smallest eigenvalues of the symmetric ``A``, printed."""
    return " ".join(f"{v:.2e}" for v in np.linalg.eigvalsh(A)[:count])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("iterations", type=int, nargs="+", help="iteration counts to stop at")
    parser.add_argument("--show", type=int, default=4, help="how many of the smallest eigenvalues")
    args = parser.parse_args()

    problem = LiftProblem(ProblemConfig())
    params = make_params(paper_task())
    x0 = problem.initial_guess(params)
    lo, hi = problem.bounds(params)
    functions = problem.solver_functions()
    _, first_order = alm._with_bounds(functions, params, jnp.asarray(lo), jnp.asarray(hi))
    settings = alm.Settings()

    @jax.jit
    def matrices(x, y, z, s):
        _, _, _, _, Jc, JG, parts = first_order(x)
        H = hessian(functions, x, y, z[: problem.n_ineq], params, parts)
        barrier = JG.weighted_gram(z / s)
        L = alm._equality_scaling(Jc, settings.equality_scaling)
        return H + barrier, Jc, jax.scipy.linalg.solve_triangular(L, Jc, lower=True)

    for k in args.iterations:
        stop_at_k = settings._replace(max_iterations=k)
        state = jax.jit(lambda s=stop_at_k: alm.solve(functions, x0, params, lo, hi, s))()
        y = state.lam + state.penalty * np.asarray(functions.eq(state.x, params))  # KKT multipliers of c
        H, Jc, Jc_scaled = map(np.asarray, matrices(state.x, y, state.z, state.s))
        rho = float(state.penalty)
        gram = Jc_scaled.T @ Jc_scaled
        null = np.linalg.svd(Jc)[2][Jc.shape[0] :].T
        print(
            f"k = {k}: μ {float(state.barrier):.1e}, ρ {rho:.0e}, violation {float(state.violation):.1e}, "
            f"objective {float(state.objective):.6f}"
        )
        print(f"  Newton matrix (ρ = {rho:.0e}): {smallest(H + rho * gram, args.show)}")
        values, vectors = np.linalg.eigh(null.T @ H @ null)
        print("  reduced Hessian on null(J_c): " + " ".join(f"{v:.2e}" for v in values[: args.show]))
        for big in (1e3, 1e4, 1e5, 1e6):
            print(f"  Newton matrix with ρ = {big:.0e}: {smallest(H + big * gram, args.show)}")
        for value, vector in zip(values[: args.show], (null @ vectors[:, : args.show]).T, strict=True):
            shares = {name: float(np.sum(vector[part] ** 2)) for name, part in problem.slices.items()}
            split = ", ".join(f"{name} {share:.2f}" for name, share in shares.items())
            print(f"  eigenvector of {value:.2e} by block: {split}")


if __name__ == "__main__":
    main()
