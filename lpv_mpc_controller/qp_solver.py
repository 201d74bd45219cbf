"""The QP solver behind the MPC: one adapter per solver, with the same four calls.

A solver adapter is set up once with the QP's fixed sparsity (:meth:`OsqpSolver.setup`), then per
QP: :meth:`~OsqpSolver.update` sends the current values of the arrays it was set up with (the
caller writes them in place), :meth:`~OsqpSolver.warm_start` starts from the primal guess x0
(or cold after :meth:`~OsqpSolver.reset`: duals zero, the solver's state as right after set-up),
:meth:`~OsqpSolver.solve` returns a :class:`QPResult`: the solution, the solver's status string,
its status class (:data:`STATUS_CLASSES`), whether the solution is a usable plan, iterations and
the solver's own solve and update time. :class:`OsqpSolver` here and
:class:`~lpv_mpc_controller.qp_daqp.DaqpSolver` (DAQP, the dense active-set solver) have these
calls; ``MPCSettings.qp_solver`` chooses one.

:class:`OsqpSolver` is OSQP (osqp >= 1.0): it talks to OSQP's compiled solver object directly
when it is there (``ext``; the Python wrapper's ``update``/``solve`` copy data and build result
namespaces, which costs more than OSQP's own warm-started solve of these small QPs) and to the
public API otherwise (``ext = None`` then :meth:`~OsqpSolver.bind`). Its own policies: the time
limit of real-time mode, the cap on an adapted rho (``osqp_rho_cap``, :meth:`~OsqpSolver.cap_rho`)
and the rule that a QP the time budget stopped almost at once is not a usable iterate.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp

# status classes of a step (MPCResult.status_class; counted in MPC.counts)
SOLVED, INACCURATE, BUDGET, FALLBACK = "solved", "inaccurate", "budget", "fallback"
STATUS_CLASSES = (SOLVED, INACCURATE, BUDGET, FALLBACK)
CONVERGED = (SOLVED, INACCURATE)  # a solution of the QP (not only its last iterate)

_S = osqp.SolverStatus
# OSQP status value -> class (one dict lookup per solve; any other status is a failure): the time
# budget or the iteration cap ran out: the iterate is usable
_CLASS_OF = {int(_S.OSQP_SOLVED): SOLVED, int(_S.OSQP_SOLVED_INACCURATE): INACCURATE,
             int(_S.OSQP_MAX_ITER_REACHED): BUDGET, int(_S.OSQP_TIME_LIMIT_REACHED): BUDGET}
_TIME_LIMIT = int(_S.OSQP_TIME_LIMIT_REACHED)
NO_TIME_LIMIT = 1e10  # OSQP's own default time_limit (it refuses 0)
# a QP stopped by the time budget after fewer ADMM iterations than this (one adaptive-rho
# interval) is answered by the shifted previous plan, not by its barely started iterate
MIN_ITERATE_ITERS = 25
SLACK_ACTIVE = 1e-6  # a soft constraint whose slack exceeds this is active (osqp_rho_cap keeps rho)
_EXT_CALLS = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")


@dataclass(slots=True)
class QPResult:
    """One solve. ``x``: the solution z = (w, s) (the solver's array: read it before the next
    solve), or None; ``usable``: x is a plan to use (solved, solved inaccurate, or the budget's
    last iterate)."""
    x: np.ndarray | None
    status: str          # the solver's status
    status_class: str    # one of STATUS_CLASSES
    usable: bool
    iterations: int
    solve_s: float       # the solver's own solve time
    update_s: float      # its data update (OSQP: with the KKT refactorisation)


def osqp_time_limit(budget_s: float) -> float:
    """OSQP's time_limit (it counts the data update with its KKT refactorisation and the solve)
    for a step budget: 90 % of it; the rest is left to the model, condensing and plan (up to
    about 1 ms at Np = 30). A tighter share cost tracking on the hard cases (measured: 60 % took
    the figure-eight from 6 m to 21 m cross-track) without helping the wall-clock p99, which
    preemption dominates on a busy machine. No budget (0): no limit."""
    return 0.9 * budget_s if budget_s > 0 else NO_TIME_LIMIT


class OsqpSolver:
    """OSQP, set up once; afterwards only values are updated in place (fixed sparsity)."""

    def __init__(self, settings, budget_s: float = 0.0, slack: slice = slice(0, 0)):
        """``settings``: the MPCSettings (eps, max_iter, rho, adaptive-rho interval, termination
        check, scaling, rho cap); ``budget_s``: the step's wall-clock budget (0: none);
        ``slack``: the slack variables' columns (the rho cap keeps rho while one is active)."""
        self.settings, self.budget_s, self.slack = settings, float(budget_s), slack
        self.rho_cap = bool(settings.osqp_rho_cap)
        self.solver = self.ext = None
        self._cold = True

    def setup(self, P, q, A, lo, up, Px, Ax, x0) -> None:
        """Set up on the upper triangle P and the constraint matrix A (CSC, their sparsity fixed
        from now on) with the arrays ``q, lo, up, Px, Ax`` (the values of P and A in CSC order)
        and ``x0`` (the warm start) that the caller updates in place between solves."""
        s = self.settings
        self.solver = osqp.OSQP()
        self.solver.setup(P, q, A, lo, up, verbose=False, polishing=False,
                          eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                          warm_starting=True, rho=s.osqp_rho,
                          adaptive_rho=s.osqp_adaptive_rho_interval > 0,
                          # a fixed interval keeps OSQP deterministic (the default adapts to timing)
                          adaptive_rho_interval=max(s.osqp_adaptive_rho_interval, 1),
                          check_termination=s.osqp_check_termination,
                          scaling=s.osqp_scaling, time_limit=osqp_time_limit(self.budget_s))
        self.data = (q, lo, up, Px, Ax, x0)
        self._y0 = np.zeros(A.shape[0])  # the duals after a reset (a failed QP's must not carry over)
        self.rho0 = float(self.solver.settings.rho)
        ext = getattr(self.solver, "_solver", None)
        self.ext = ext if all(hasattr(ext, n) for n in _EXT_CALLS) else None
        self.bind()

    def bind(self) -> None:
        """Bind the compiled solver's calls once (call again after setting ``ext``; ``ext = None``
        selects the public API)."""
        ext = self.ext
        if ext is not None:
            self.update_vec, self.update_mat = ext.update_data_vec, ext.update_data_mat
            self._warm, self._run = ext.warm_start, ext.solve

    def update(self) -> None:
        """Send the current values of q, lo, up and of P and A (their sparsity unchanged)."""
        q, lo, up, Px, Ax, _ = self.data
        if self.ext is None:
            self.solver.update(q=q, l=lo, u=up, Px=Px, Ax=Ax)
            return
        self.update_vec(q, lo, up)
        self.update_mat(Px, None, Ax, None)

    def warm_start(self) -> None:
        """Start the next solve from x0 (the duals of the last solve kept); after a reset, cold:
        duals zero and rho at its initial value, as right after set-up."""
        x0 = self.data[5]
        if self._cold:
            self._cold = False
            if self.ext is not None:
                self.ext.update_rho(self.rho0)
                self._warm(x0, self._y0)
            else:
                self.solver.update_settings(rho=self.rho0)
                self.solver.warm_start(x=x0, y=self._y0)
        elif self.ext is not None:
            self._warm(x0, None)
        else:
            self.solver.warm_start(x=x0)

    def reset(self) -> None:
        """Forget the duals and rho: the next warm start is cold."""
        self._cold = True

    def solve(self) -> QPResult:
        """Solve (after update and warm_start); a rho the solve adapted upwards is capped for the
        next QP when osqp_rho_cap is set."""
        if self.ext is None:
            r = self.solver.solve(raise_error=False)
            x, info = r.x, r.info
        else:
            self._run()
            x, info = self.ext.solution.x, self.ext.info
        if info.rho_updates and self.rho_cap:
            self.cap_rho(x)
        return self._result(x, info)

    def result(self) -> QPResult:
        """The result of the last solve, read again from the compiled solver."""
        return self._result(self.ext.solution.x, self.ext.info)

    @staticmethod
    def _result(x, info) -> QPResult:
        cls = _CLASS_OF.get(info.status_val, FALLBACK)
        usable = x is not None and cls is not FALLBACK and not (
            cls is BUDGET and info.iter < MIN_ITERATE_ITERS and info.status_val == _TIME_LIMIT)
        return QPResult(x, info.status, cls, usable, info.iter, info.solve_time, info.update_time)

    def cap_rho(self, x) -> None:
        """After a solve that adapted rho: a rho above osqp_rho goes back to osqp_rho for the next
        QP (one KKT refactorisation). OSQP's adaptation inside a hard QP (measured: the U-turn's
        steady turn, where only the du boxes are active) jumps rho to 0.2-1, where the next QPs
        take 200-400 iterations instead of 8-48; a rho adapted downwards is kept, and so is the
        rho of a QP whose soft constraints are active (a slack above SLACK_ACTIVE): those QPs
        (an infeasible timed path, a far-off start) converge faster at the larger rho."""
        slack = x[self.slack] if x is not None else None
        if slack is not None and slack.size and float(np.max(np.abs(slack))) > SLACK_ACTIVE:
            return
        inner = getattr(self.solver, "_solver", None)  # the compiled solver: the rho in use
        get = getattr(inner, "get_settings", None)
        if get is not None and get().rho <= self.rho0:
            return
        if inner is not None and hasattr(inner, "update_rho"):
            inner.update_rho(self.rho0)
        else:  # an OSQP whose rho cannot be read: reset
            self.solver.update_settings(rho=self.rho0)

    def time_limit_setter(self):
        """A function that sets the time limit [s] of the next solves (the settings read once,
        now), or None when the solver's time limit cannot be changed between solves (the public
        API)."""
        ext = self.ext
        if ext is None:
            return None
        settings = ext.get_settings()

        def set_limit(seconds: float) -> None:
            settings.time_limit = max(seconds, 1e-7)  # positive: OSQP refuses 0
            ext.update_settings(settings)
        return set_limit
