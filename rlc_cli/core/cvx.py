"""Solving a cvxpy problem that was built once (Parameters, DPP) with PIQP: status and wall time of one solve."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import cvxpy as cp


def solve_piqp(problem: cp.Problem, solver) -> tuple[str, float]:
    """(status, ms) of `problem.solve` with PIQP at `solver.eps` (absolute and relative) and `solver.max_iter`; a
    solver failure is the status "solver_error: ...", never an exception (the caller falls back)."""
    import cvxpy as cp
    t0 = time.perf_counter()
    try:
        problem.solve(solver=cp.PIQP, eps_abs=solver.eps, eps_rel=solver.eps, max_iter=solver.max_iter)
        status = problem.status
    except cp.SolverError as e:
        status = f"solver_error: {e}"
    return status, (time.perf_counter() - t0) * 1e3
