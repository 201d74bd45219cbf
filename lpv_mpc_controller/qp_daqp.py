"""DAQP, the dense dual active-set solver, behind the solver adapter's calls (``qp_solver: daqp``).

The condensed QP is small and dense (Np = 30, Nc = 15: 33 decisions, 225 rows), so an active-set
method solves it exactly in a few iterations, where OSQP's ADMM stops at its tolerance. DAQP
(daqp >= 0.8.1, ``daqp.Model``) takes the QP densely: the Hessian H (nz, nz), the gradient f, the
constraint rows after the box A (m - nd, nz, row-major) and the bounds of all m rows, whose first
nd (the box -1 <= w <= 1 of the scaled increments) DAQP takes as simple bounds on the first nd
decisions. The slacks are decisions as in OSQP's QP (qp_layout), with the same quadratic penalty;
DAQP's own soft constraints are not used. The assembling kernels write H (the workspace's ``P``)
and A (``Ad``) in place when the workspace's ``dense`` flag is set (workspace.Workspace); the
model keeps references to these arrays (C-contiguous float64: no copies) and :meth:`update` only
tells it which ones changed.

Warm start: DAQP keeps the working set (the active constraints) of its last solve and starts the
next one from it, the previous step's active set; :meth:`warm_start` therefore has nothing to
send (the primal guess x0 is OSQP's warm start), and :meth:`reset` clears the working set (DAQP's
constraint senses back to inactive), so the next solve is cold, as right after set-up.

Status classes (qp_solver.STATUS_CLASSES): optimal is ``solved`` (DAQP solves to its primal
feasibility tolerance 1e-6 and dual tolerance, i.e. exactly for this QP's scale); DAQP has no
inaccurate solution. Its iteration cap (``max_iter``) and time limit (the budget) are ``budget``:
a dual active-set iterate is not primal feasible, so the step answers with the shifted previous
plan (not usable, as OSQP's barely started iterate); anything else (infeasible: the hard steering
rows cannot hold, cycling, a Hessian that is not positive definite) is ``fallback``.

Time budget: the same share of the step's budget as OSQP's (:func:`qp_solver.osqp_time_limit`)
is DAQP's ``time_limit`` (checked between its iterations); the update (a Cholesky factorisation
of H and the rows' transformation) runs before it and is not limited, it is bounded by the QP's
size (measured: tens of microseconds at Np = 30). The Python API allocates the returned solution
and the dual vector on each solve.
"""
from __future__ import annotations

import time

import numpy as np

from lpv_mpc_controller.qp_solver import BUDGET, FALLBACK, SOLVED, QPResult, osqp_time_limit

try:
    import daqp
except ImportError:  # pragma: no cover - daqp is an install requirement
    daqp = None

# DAQP exit flags (daqp's constants.h)
EXIT_OPTIMAL, EXIT_SOFT_OPTIMAL = 1, 2
EXIT_ITERLIMIT, EXIT_TIMELIMIT = -4, -7
_CLASS_OF = {EXIT_OPTIMAL: SOLVED, EXIT_SOFT_OPTIMAL: SOLVED, EXIT_ITERLIMIT: BUDGET, EXIT_TIMELIMIT: BUDGET}
_STATUS = {1: "optimal", 2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
           -4: "iteration limit reached", -5: "nonconvex", -6: "overdetermined initial active set",
           -7: "time limit reached", -8: "unsupported"}
NO_TIME_LIMIT = 0.0  # DAQP's default: no time limit


def status_text(flag: int) -> str:
    """DAQP's exit flag as a word (``daqp <flag>`` for one this module does not know)."""
    return _STATUS.get(int(flag), f"daqp {int(flag)}")


class DaqpSolver:
    """DAQP on the dense QP, set up once; afterwards the arrays it holds are rewritten in place."""

    def __init__(self, settings, budget_s: float = 0.0, slack: slice = slice(0, 0)):
        """``settings``: the MPCSettings (max_iter is DAQP's iteration cap); ``budget_s``: the
        step's wall-clock budget (0: none); ``slack``: the slack variables' columns (unused: DAQP
        has no step size to keep)."""
        if daqp is None:
            raise RuntimeError("qp_solver daqp needs the daqp package (pip install daqp)")
        self.settings, self.budget_s, self.slack = settings, float(budget_s), slack
        self.solver = None
        self.ext = None  # no compiled-object shortcut (the name is the adapters' common interface)
        self._cold = True

    def setup(self, H, f, A, lo, up, x0) -> None:
        """Set up on the dense symmetric H (nz, nz), f (nz,), the rows A (m - nd, nz) and the
        bounds lo, up (m,) whose first m - len(A) entries bound the first decisions; ``x0`` is
        the primal warm start of the adapter interface (unused). The caller rewrites these arrays
        in place between solves; they must stay C-contiguous float64 (the model reads them)."""
        for name, a in (("H", H), ("f", f), ("A", A), ("lo", lo), ("up", up)):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"DaqpSolver: {name} must be C-contiguous float64")
        self.data = (H, f, A, lo, up, x0)
        self._inactive = np.zeros(lo.shape[0], dtype=np.intc)  # every row an inequality, inactive
        self.solver = daqp.Model()
        self.solver.settings = {"iter_limit": int(self.settings.max_iter),
                                "time_limit": self._limit(osqp_time_limit(self.budget_s))}
        flag = self.solver.setup(H, f, A, up, lo, self._inactive)
        self._setup_flag = int(flag[0] if isinstance(flag, tuple) else flag)
        self._update_flag, self._update_s = None, 0.0
        self._cold = False

    @staticmethod
    def _limit(seconds: float) -> float:
        return NO_TIME_LIMIT if seconds >= 1e9 else max(float(seconds), 1e-7)

    def bind(self) -> None:
        """Nothing to bind (the adapter interface's call)."""

    def update(self) -> None:
        """Tell DAQP that H, f, A and the bounds changed (their values, in the arrays it holds; DAQP
        factorises H and transforms the rows here, timed as the result's update_s); after a reset
        also that every constraint is inactive (a cold start)."""
        H, f, A, lo, up, _ = self.data
        t0 = time.perf_counter()
        if self._cold:
            self._cold = False
            self._update_flag = self.solver.update(H=H, f=f, A=A, bupper=up, blower=lo, sense=self._inactive)
        else:
            self._update_flag = self.solver.update(H=H, f=f, A=A, bupper=up, blower=lo)
        self._update_s = time.perf_counter() - t0

    def warm_start(self) -> None:
        """Nothing to send: DAQP starts from its last working set (the previous step's active
        set), or from none after a reset."""

    def reset(self) -> None:
        """Forget the working set: the next solve is cold."""
        self._cold = True

    def solve(self) -> QPResult:
        """Solve (after update); a failed update (H not positive definite) is a fallback."""
        if self._update_flag is not None and int(self._update_flag) < 0:
            flag, x, iters, t = int(self._update_flag), None, 0, 0.0
        else:
            x, _, flag, info = self.solver.solve()
            flag, iters, t = int(flag), int(info["iterations"]), float(info["solve_time"])
        cls = _CLASS_OF.get(flag, FALLBACK)
        usable = cls is SOLVED and x is not None
        if cls is not SOLVED:
            self._cold = True  # a failed or stopped solve's working set must not carry over
        self._last = QPResult(x if usable else None, status_text(flag), cls, usable, iters, t, self._update_s)
        return self._last

    def result(self) -> QPResult:
        """The result of the last solve."""
        return self._last

    def time_limit_setter(self):
        """A function that sets DAQP's time limit [s] for the next solves."""
        solver = self.solver

        def set_limit(seconds: float) -> None:
            solver.settings = {"time_limit": max(float(seconds), 1e-7)}
        return set_limit
