"""Condensed MPC controllers on OSQP: lpv (default), lpv-thesis, ltv, lti and nmpc.

All formulations share one QP: decisions are the input increments du over the control horizon
Nc (thesis 4.3-4.7, state augmented with the previous input) plus three slack variables for the
soft state constraints; the prediction over Np steps is the discretised model
x_{i+1} = Ad_i x_i + Bd_i u_i + c_i. The formulations differ only in where the continuous model of
each step (A_i, B_i, c_i) comes from; ``MPCSettings.discretisation`` says how it is discretised
(euler, the thesis's: Ad = I + Ts A; rk4; zoh, exact: :func:`model.discretise`, docs/prediction.md):

- ``lpv-thesis``: thesis LPV factorisation A(Vx, Vy, psi, delta), B(delta), c = 0, scheduled on the
  previous step's prediction shifted by one step (first point: the current state).
- ``lpv``: the same, plus the heading sensitivity of the position rows at the scheduled point
  (d(X', Y')/d psi and its affine term). The thesis factorisation holds psi only as a scheduling
  parameter, so its QP sees no effect of heading on position inside the horizon.
- ``ltv``: one Jacobian linearisation at the current state and last input, with affine term.
- ``lti``: one fixed linearisation for the whole run (the thesis's "Linear MPC").
- ``nmpc``: re-linearise along the nonlinear predicted trajectory and re-solve until the input
  plan converges (sequential QP on the nonlinear horizon problem: Euler, RK4 or exponential-Euler
  steps of the nonlinear model per the discretisation).

OSQP is set up once; afterwards only values are updated in place (fixed sparsity). Solves are
warm-started from the shifted previous plan. A QP that fails is counted and answered by the
shifted previous plan (documented fallback), never by a NaN or an exception.

The arithmetic around OSQP (LPV model, condensing, QP assembly, plan) runs in compiled kernels
(:mod:`lpv_mpc_controller.kernels`, numba) when numba is installed; the numpy methods below
(``*_numpy``) are the reference implementation and the fallback, and a test checks they agree.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from av_foundation.model import dynamics
from av_foundation.params import ControllerConfig
from av_foundation import model
from lpv_mpc_controller import kernels
from av_foundation.linearisation import jacobians, lpv_matrices

_S = osqp.SolverStatus
_SOLVED = {_S.OSQP_SOLVED, _S.OSQP_SOLVED_INACCURATE}
_BUDGET = {_S.OSQP_MAX_ITER_REACHED, _S.OSQP_TIME_LIMIT_REACHED}  # ran out: the iterate is usable
# status classes of a step (MPCResult.status_class; counted in MPC.counts)
SOLVED, INACCURATE, BUDGET, FALLBACK = "solved", "inaccurate", "budget", "fallback"
STATUS_CLASSES = (SOLVED, INACCURATE, BUDGET, FALLBACK)
# OSQP status value -> class (one dict lookup per step; any other status is a failure)
_CLASS_OF = {int(_S.OSQP_SOLVED): SOLVED, int(_S.OSQP_SOLVED_INACCURATE): INACCURATE,
             **{int(v): BUDGET for v in _BUDGET}}
INF = 1e30  # OSQP_INFTY
NO_TIME_LIMIT = 1e10  # OSQP's own default time_limit (it refuses 0)
# a QP stopped by the time budget after fewer ADMM iterations than this (one adaptive-rho
# interval) is answered by the shifted previous plan, not by its barely started iterate
MIN_ITERATE_ITERS = 25
_TIME_LIMIT = int(_S.OSQP_TIME_LIMIT_REACHED)
SLACK_ACTIVE = 1e-6  # a soft constraint whose slack exceeds this is active (osqp_rho_cap keeps rho)
I6 = np.eye(6)
_lpv_arrays = model.vectorised(model.lpv)
_heading_arrays = model.vectorised(model.heading)
_rk4_clamped = model.vectorised(model.rk4_clamped)


@dataclass(slots=True)
class MPCResult:
    """One controller step. ``u`` is the command to apply: (delta [rad], a [m/s^2])."""
    u: np.ndarray
    du_plan: np.ndarray          # (Nc, 2) planned increments
    u_plan: np.ndarray           # (Np, 2) planned inputs
    x_pred: np.ndarray           # (Np + 1, 6) predicted states, x_pred[0] = current state
    status: str                  # OSQP status of the last QP, or "fallback: ..."
    solved: bool                 # False when the fallback plan was used (a plan of this step's QP otherwise)
    qp_iterations: int           # OSQP iterations (summed over NMPC re-linearisations)
    qp_solve_s: float            # OSQP's own solve time (summed)
    step_s: float                # the whole step: model evaluation, condensing, update, solve
    n_qp: int = 1                # QPs solved in this step (NMPC: re-linearisations)
    qp_update_s: float = 0.0     # OSQP's data update incl. KKT refactorisation (summed)
    limits: object = None        # the Constraints the plan was computed under

    @property
    def active(self) -> dict:
        """Constraints the plan touches (computed on demand, for diagnostics): counts of planned
        steps at the steering-rate, acceleration-rate and steering limits, and the slacks of the
        soft Vx / Vy / Vx' constraints (0 when satisfied)."""
        c, tol = self.limits, 1e-6
        nc = self.du_plan.shape[0]
        return {
            "ddelta": int(np.sum(np.abs(self.du_plan[:, 0]) >= c.ddelta_max - tol)),
            "daccel": int(np.sum(np.abs(self.du_plan[:, 1]) >= c.daccel_max - tol)),
            "delta": int(np.sum(np.abs(self.u_plan[:nc, 0]) >= c.delta_max - tol)),
            "soft_vx": float(self.slack[0]), "soft_vy": float(self.slack[1]), "soft_accel": float(self.slack[2]),
        }
    slack: np.ndarray = field(default_factory=lambda: np.zeros(3))  # soft Vx, Vy, accel violations
    status_class: str = SOLVED   # solved | inaccurate (OSQP_SOLVED_INACCURATE) | budget (time budget or
    #                              iteration cap ran out: the best iterate, clipped to the hard limits) | fallback


class _QP:
    """Update-and-solve on an OSQP instance set up once.

    Talks to OSQP's compiled solver object directly when it is there (osqp >= 1.0): the Python
    wrapper's ``update``/``solve`` copy data and build result namespaces, which costs more than
    OSQP's own warm-started solve of these small QPs. Falls back to the public API otherwise.
    """

    def __init__(self, solver, q, l, u, Px, Ax, x0):
        """``q, l, u, Px, Ax, x0``: the arrays (updated in place by the caller) sent at each solve."""
        self.solver = solver
        self.data = (q, l, u, Px, Ax, x0)
        ext = getattr(solver, "_solver", None)
        self.ext = ext if all(hasattr(ext, n) for n in ("update_data_vec", "update_data_mat", "warm_start",
                                                          "solve", "info", "solution")) else None
        if self.ext is not None:  # the compiled solver's calls, bound once
            self.update_vec, self.update_mat = ext.update_data_vec, ext.update_data_mat
            self.warm_start, self.run = ext.warm_start, ext.solve

    def solve(self, cold=None):
        """Send the current data and warm start, solve; returns (solution x or None, info).
        ``cold``: called after the data update instead of the warm start (resets the duals)."""
        q, l, u, Px, Ax, x0 = self.data
        ext = self.ext
        if ext is None:
            s = self.solver
            s.update(q=q, l=l, u=u, Px=Px, Ax=Ax)
            if cold is not None:
                cold()
            else:
                s.warm_start(x=x0)
            r = s.solve(raise_error=False)
            return r.x, r.info
        self.update_vec(q, l, u)
        self.update_mat(Px, None, Ax, None)
        if cold is not None:
            cold()
        else:
            self.warm_start(x0, None)
        self.run()
        return ext.solution.x, ext.info


class MPC:
    """A condensed MPC of one formulation. Call :meth:`step` once per control period."""

    def __init__(self, cfg: ControllerConfig, operating_point=None, *, compiled: bool | None = None,
                 realtime: bool = False):
        """``compiled``: use the numba kernels (default: when numba is available). ``realtime``:
        enforce the wall-clock time budget (``time_budget`` x Ts) inside OSQP; without it a step
        is bounded by the iteration cap alone and its result does not depend on the machine's
        load (offline runs, PSO, lock-step)."""
        self.compiled = kernels.AVAILABLE if compiled is None else bool(compiled)
        if self.compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled kernels requested but numba is not available")
        self.cfg = cfg
        self.p = cfg.vehicle
        self._P = model.params_tuple(cfg.vehicle)
        self.c = cfg.constraints
        s = cfg.mpc
        self.N, self.Nc, self.ts = s.horizon, s.control_horizon, s.ts
        self.discretisation = s.discretisation  # euler | rk4 | zoh (model.discretise)
        self._disc = model.DISCRETISATIONS.index(s.discretisation)
        self.formulation = cfg.formulation
        self.nd = 2 * self.Nc
        self.nz = self.nd + 3
        self.qp_failures = 0  # running count over the MPC's life (fallback steps)
        self.counts = dict.fromkeys(STATUS_CLASSES, 0)  # running count of each step's status class
        self.realtime = bool(realtime)
        self.budget_s = s.time_budget * s.ts if realtime else 0.0  # per-step wall-clock budget (0: none)
        self._build_qp()
        nd = self.nd
        self._diag_s = (np.arange(nd, self.nz), np.arange(nd, self.nz))
        self.set_weights(cfg.weights)
        self.operating_point = None
        if self.formulation in ("lpv", "lpv-thesis"):
            self._init_lpv_constants()
        if self.formulation == "lti" and operating_point is not None:
            self.set_operating_point(*operating_point)
        self.reset()
        self._bind_fast()
        if self.compiled:
            self._warm_up()

    def _bind_fast(self):
        """Choose the written-out step for compiled ``lpv``, ``lpv-thesis``, ``ltv`` and ``lti`` on
        OSQP's compiled solver (call again after changing ``_qp``'s calls; ``_qp.ext = None`` selects the
        public API)."""
        qp = self._qp
        self._fast = None
        if self.compiled and qp.ext is not None and self.formulation in kernels.MODELS:
            self._fast = (self.ws.f, self.ws.i, qp.update_vec, qp.update_mat, qp.warm_start, qp.run, qp.ext,
                          qp.data, kernels.MODELS[self.formulation])

    def _warm_up(self):
        """Call each kernel of this formulation once on the workspace, so that loading (or, on a
        machine's first run, compiling) the compiled code happens here and not in the first
        control period. Only per-step parts of the workspace are written; they are recomputed
        at every step."""
        N, Nc = self.N, self.Nc
        x0 = np.zeros(6)
        x0[0] = max(self.c.vx_min, 1.0)
        u0, ref, du = np.zeros(2), np.zeros((N, 6)), np.zeros((Nc, 2))
        ws = self.ws
        if self.formulation in kernels.MODELS:
            if self.formulation != "lti":  # lti's model is set once, by set_operating_point
                px, pu = self._no_prev
                kernels.step_assemble(ws.f, ws.i, x0, u0, ref, px, pu, du, False,
                                      kernels.MODELS[self.formulation])
        else:
            kernels.rollout(ws.f, ws.i, x0, np.zeros((N, 2)), np.empty((N + 1, 6)), True)
            kernels.assemble(ws.f, ws.i, x0, u0, ref, du)
        kernels.finish(ws.f, ws.i, np.zeros(self.nz), u0, np.empty(self._nout))

    # ------------------------------------------------------------------ setup
    def _build_qp(self):
        """Fixed sparsity: rows [du box | delta | Vx lo | Vx hi | Vy hi | Vy lo | Vx' lo | Vx' hi],
        columns [w | s].

        Decisions are scaled increments w = du / du_max (|w| <= 1), which conditions the QP well.
        One slack per soft family (Vx, Vy, net acceleration) relaxes both sides of every row of
        the family (row + s >= lo, row - s <= hi) with a quadratic penalty, so the QP is always
        feasible; a negative slack only tightens, so the optimum never takes one. Row i of a soft
        block depends only on the increments du_0..du_min(i, Nc-1) (lower block-triangular), and
        only those entries are stored.
        """
        N, Nc, nd, nz = self.N, self.Nc, self.nd, self.nz
        c = self.c
        r_delta, b = nd, nd + Nc
        m = b + 6 * N
        self.r_delta, self.r_dense, self.m = r_delta, b, m
        # du_l moves u_i for l <= min(i, Nc - 1)
        self.k_active = [min(i, Nc - 1) + 1 for i in range(N)]
        mask = np.zeros((nz, m), dtype=bool)  # pattern of the transposed constraint matrix
        mask[np.arange(nd), np.arange(nd)] = True
        for j in range(Nc):
            mask[2 * np.arange(j + 1), r_delta + j] = True
        for k in range(6):
            for i in range(N):
                mask[:2 * self.k_active[i], b + k * N + i] = True
        mask[nd + np.repeat([0, 0, 1, 1, 2, 2], N), b + np.arange(6 * N)] = True
        A_idx = np.flatnonzero(mask.ravel())
        pm = np.zeros((nz, nz), dtype=bool)  # Hessian: dense w block, diagonal slack block
        pm[:nd, :nd] = np.tril(np.ones((nd, nd), dtype=bool))
        pm[np.arange(nd, nz), np.arange(nd, nz)] = True
        P_idx = np.flatnonzero(pm.ravel())  # P symmetric: rows of tril(P) = columns of triu(P)
        ws = self.ws = kernels.Workspace(N, Nc, nz, m, len(P_idx), len(A_idx), r_delta, b)
        ws.P_idx[:], ws.A_idx[:] = P_idx, A_idx
        ws.ncols[:] = 2 * np.array(self.k_active)
        ws.hold[:] = np.array(self.k_active) - 1  # u_i = u_{min(i, Nc-1)}
        self.P_idx, self.A_idx, self.ncols, self._hold = ws.P_idx, ws.A_idx, ws.ncols, ws.hold
        # named views into the workspace (the arrays the kernels and the numpy path share)
        for name in ("A", "B", "cvec", "sched_x", "sched_u", "xf", "Gs", "P", "Mt", "q", "l", "u",
                     "Px", "Ax", "dscale", "r2", "q2"):
            setattr(self, name, getattr(ws, name))
        self._z0 = ws.z0
        p = self.p
        ws.vp[:] = (p.mass, p.inertia_z, p.cornering_front, p.cornering_rear, p.lf, p.lr, p.mu * p.g)
        ws.lim[:] = (c.vx_min, c.vx_max, c.vy_ratio, c.accel_min, c.accel_max, c.delta_max, self.ts, self._disc)
        self.dscale[:] = np.tile([c.ddelta_max, c.daccel_max], Nc)
        self._init_servo(self.cfg.mpc.servo_tau)
        Mt = self.Mt
        Mt[np.arange(nd), np.arange(nd)] = 1.0
        for j in range(Nc):
            Mt[2 * np.arange(j + 1), r_delta + j] = c.ddelta_max
        # slack columns: + on lower-bounded rows, - on upper-bounded rows
        for k, (col, sign) in enumerate(((0, 1.0), (0, -1.0), (1, -1.0), (1, 1.0), (2, 1.0), (2, -1.0))):
            Mt[nd + col, b + k * N: b + (k + 1) * N] = sign
        indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=1))])
        indices = np.concatenate([np.flatnonzero(mask[col]) for col in range(nz)])
        A = sp.csc_matrix((Mt.ravel()[A_idx], indices, indptr), shape=(m, nz))
        self.P[:nd, :nd] = np.eye(nd)
        self.P[nd:, nd:] = np.eye(3)
        p_indptr = np.concatenate([[0], np.cumsum(pm.sum(axis=1))])
        p_indices = np.concatenate([np.flatnonzero(pm[j]) for j in range(nz)])
        P = sp.csc_matrix((self.P.ravel()[P_idx], p_indices, p_indptr), shape=(nz, nz))
        # positions in Ax of the prediction-dependent entries (the compiled path writes them directly)
        ws.apos[:] = -1
        for k in range(6):
            for i in range(N):
                cols = np.arange(2 * self.k_active[i])
                ws.apos[k, i, cols] = np.searchsorted(A_idx, cols * m + b + k * N + i)
        self.Ax[:] = Mt.ravel()[A_idx]  # constant entries; the rest is written at every step
        self.l[:], self.u[:] = -INF, INF
        self.l[:nd], self.u[:nd] = -1.0, 1.0
        s = self.cfg.mpc
        self.solver = osqp.OSQP()
        self.solver.setup(P, self.q, A, self.l, self.u, verbose=False, polishing=False,
                          eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                          warm_starting=True, rho=s.osqp_rho,
                          adaptive_rho=s.osqp_adaptive_rho_interval > 0,
                          # a fixed interval keeps OSQP deterministic (the default adapts to timing)
                          adaptive_rho_interval=max(s.osqp_adaptive_rho_interval, 1),
                          check_termination=s.osqp_check_termination,
                          scaling=s.osqp_scaling, time_limit=self._osqp_time_limit(self.budget_s))
        self._qp = _QP(self.solver, self.q, self.l, self.u, self.Px, self.Ax, self._z0)
        self._y0 = np.zeros(m)  # OSQP's duals after a reset (a failed QP's duals must not carry over)
        self._rho0 = float(self.solver.settings.rho)
        self._rho_cap = bool(s.osqp_rho_cap)
        self._cold = False
        self._nout = nd + 2 * N + 6 * (N + 1) + 3  # du | u_plan | x_pred | slack of one result
        self.G = np.zeros((N, 6, nd))    # numpy path: sensitivity of x_{i+1} to the increments du
        self._no_prev = (np.zeros((N + 1, 6)), np.zeros((N, 2)))
        self._xs = np.empty((N + 1, 6))  # nmpc's rollout between re-linearisations
        self._S0 = np.zeros((6, nd))
        self._pu_sched = None  # numpy path: the previous plan _schedule reads when the servo filters it
        self._sched_in = (np.zeros(2), np.zeros((N, 2)))  # compiled general path: servo_schedule's output
        self._warm = np.zeros((Nc, 2))
        # per-step views used by _condense (the arrays are allocated once and updated in place)
        self._cviews = [(self.A[i], self.xf[i], self.xf[i + 1], i, self.G[i],
                         self.G[i].reshape(6, Nc, 2)[:, :self.k_active[i], :], self.B[i][:, None, :])
                        for i in range(N)]

    def _init_servo(self, tau):
        """Constants of the steering servo the prediction assumes (first-order lag ``tau``, 0: none).

        With the servo, the road-wheel angle the model sees in step i is the servo angle's exact mean
        over the step (ZOH command c_i): dbar_i = beta s_i + (1 - beta) c_i, s_{i+1} = alpha s_i +
        (1 - alpha) c_i, alpha = exp(-Ts / tau), beta = tau (1 - alpha) / Ts, from the servo's angle s0
        at the plan's start. It is linear in the increments, so only the free response and the
        sensitivity change (kernels.Workspace)."""
        N, ts = self.N, self.ts
        sv = self.ws.servo
        sv[:] = 0.0
        self.servo_tau = float(tau)
        self._servo_on = self.servo_tau > 0.0
        self._servo_H = None
        if not self._servo_on:
            return
        alpha = math.exp(-ts / self.servo_tau)
        beta = self.servo_tau * (1.0 - alpha) / ts
        sv[1], sv[2], sv[3] = alpha, beta, 1.0
        sv[4:] = beta * alpha ** np.arange(N)
        # numpy path: the factor of each increment's effect on step i's applied input (steering:
        # its filtered step 1 - beta alpha^(i - l); acceleration: 1)
        self._servo_H = []
        for i in range(N):
            k = self.k_active[i]
            h = np.ones((k, 2))
            h[:, 0] = 1.0 - sv[4 + i - np.arange(k)]
            self._servo_H.append(h)

    def set_disturbance(self, d):
        """The estimated additive disturbance (Vx', Vy', yaw rate') [m/s^2, m/s^2, rad/s^2], held over
        the horizon: Ts d enters every step's affine term (None or zeros: off)."""
        dist = self.ws.dist
        dist[:] = 0.0
        if d is not None:
            dist[0], dist[1], dist[3] = self.ts * d[0], self.ts * d[1], self.ts * d[2]

    def applied_plan(self, u_plan, s0):
        """The inputs the prediction applies for the command plan u_plan (N, 2): steering filtered by the
        servo from its angle s0 (mean over each step), acceleration as commanded; u_plan itself when
        the servo is off."""
        if not self._servo_on:
            return u_plan
        sv = self.ws.servo
        alpha, beta = sv[1], sv[2]
        out = np.array(u_plan, dtype=float)
        s = float(s0)
        for i in range(out.shape[0]):
            c = out[i, 0]
            out[i, 0] = beta * s + (1.0 - beta) * c
            s = alpha * s + (1.0 - alpha) * c
        return out

    def _servo_schedule(self, u_prev, has_prev):
        """Reference of kernels.servo_schedule: (u to linearise at, previous plan to schedule on)."""
        pu = self.prev_u_plan if has_prev else self._no_prev[1]
        if not self._servo_on:
            return u_prev, pu
        s0 = self.ws.servo[0]
        us = np.array([s0, u_prev[1]])
        if not has_prev:
            return us, pu
        ap = pu.copy()
        ap[1:] = self.applied_plan(pu[1:], s0)
        return us, ap

    def set_weights(self, weights):
        """Change Q and R (takes effect at the next step; sparsity unchanged)."""
        N = self.N
        qv = np.tile(np.asarray(weights.q, dtype=float), N)
        qv[-6:] *= self.cfg.mpc.terminal_weight
        self.qbar = qv
        self.qbar2 = 2.0 * qv
        self.rbar = np.tile(np.asarray(weights.r, dtype=float), self.Nc)
        self.r2[:] = 2.0 * self.rbar * self.dscale ** 2
        self.rdiag2 = np.diag(self.r2)
        self.q2[:] = self.qbar2.reshape(N, 6)
        self.P[self._diag_s] = 2.0 * self.cfg.mpc.slack_weight  # constant slack block
        nd = self.nd
        self.Px[nd * (nd + 1) // 2:] = 2.0 * self.cfg.mpc.slack_weight  # its values, after the w block
        self.weights = weights

    def set_operating_point(self, x_op, u_op):
        """Fix the linearisation of ``lti`` at (x_op, u_op) for the whole run."""
        x_op = np.asarray(x_op, dtype=float).reshape(1, 6)
        u_op = np.asarray(u_op, dtype=float).reshape(1, 2)
        Jx, Ju = jacobians(x_op, u_op, self.p)
        f0 = np.array(dynamics(x_op[0], u_op[0], self.p))
        c0 = f0 - Jx[0] @ x_op[0] - Ju[0] @ u_op[0]
        self.operating_point = (x_op[0].copy(), u_op[0].copy())
        self._set_affine(Jx[0], Ju[0], c0)

    def _set_affine(self, Jx, Ju, c0):
        """The whole horizon's model: the continuous affine model x' = Jx x + Ju u + c0,
        discretised (euler: I + Ts Jx, Ts Ju, Ts c0, as always; rk4 / zoh: model.discretise_arrays)."""
        if self._disc == 0:
            self.A[:] = I6 + self.ts * Jx
            self.B[:] = self.ts * Ju
            self.cvec[:] = self.ts * c0
            return
        Ad, Bd, cd = model.discretise_arrays(Jx[None], Ju[None], c0[None], self.ts, self._disc)
        self.A[:], self.B[:], self.cvec[:] = Ad[0], Bd[0], cd[0]

    @staticmethod
    def _osqp_time_limit(budget_s: float) -> float:
        """OSQP's time_limit (it counts the data update with its KKT refactorisation and the
        solve) for a step budget: 90 % of it; the rest is left to the model, condensing and plan
        (up to about 1 ms at Np = 30). A tighter share cost tracking on the hard cases (measured:
        60 % took the figure-eight from 6 m to 21 m cross-track) without helping the wall-clock
        p99, which preemption dominates on a busy machine."""
        return 0.9 * budget_s if budget_s > 0 else NO_TIME_LIMIT

    def reset(self, u_prev=None):
        """Forget the previous plan (scheduling falls back to the current state, warm start zero)
        and OSQP's duals and step size rho (restored at the next solve), so nothing of an earlier
        step carries over. The running counts (``qp_failures``, ``counts``) are kept."""
        self.prev_x_pred = None
        self.prev_u_plan = None
        self.prev_du = np.zeros((self.Nc, 2))
        self._cold = True

    def _cap_rho(self, z):
        """After a solve that adapted rho: a rho above osqp_rho goes back to osqp_rho for the next
        QP (one KKT refactorisation). OSQP's adaptation inside a hard QP (measured: the U-turn's
        steady turn, where only the du boxes are active) jumps rho to 0.2-1, where the next QPs
        take 200-400 iterations instead of 8-48; a rho adapted downwards is kept, and so is the
        rho of a QP whose soft constraints are active (a slack above SLACK_ACTIVE): those QPs
        (an infeasible timed path, a far-off start) converge faster at the larger rho."""
        if z is not None and float(np.max(np.abs(z[self.nd:]))) > SLACK_ACTIVE:
            return
        inner = getattr(self.solver, "_solver", None)  # the compiled solver: the rho in use
        get = getattr(inner, "get_settings", None)
        if get is not None and get().rho <= self._rho0:
            return
        if inner is not None and hasattr(inner, "update_rho"):
            inner.update_rho(self._rho0)
        else:  # an OSQP whose rho cannot be read: reset
            self.solver.update_settings(rho=self._rho0)

    def _cold_start(self):
        """After a reset: OSQP's duals to zero and rho to its initial value (as right after setup)."""
        self._cold = False
        ext = self._qp.ext
        if ext is not None:
            ext.update_rho(self._rho0)
            ext.warm_start(self._z0, self._y0)
        else:
            self.solver.update_settings(rho=self._rho0)
            self.solver.warm_start(x=self._z0, y=self._y0)

    # ------------------------------------------------------------------ models
    def _schedule(self, x0, u_prev):
        """Scheduling trajectory: previous prediction shifted by one step; first point = now."""
        N = self.N
        if self.prev_x_pred is None:
            self.sched_x[:] = x0
            self.sched_u[:] = u_prev
        else:
            self.sched_x[:] = self.prev_x_pred[1:]
            self.sched_x[0] = x0
            pu = self.prev_u_plan if self._pu_sched is None else self._pu_sched  # (with the servo: filtered)
            self.sched_u[:N - 1] = pu[1:]
            self.sched_u[N - 1] = pu[N - 1]
        vmin = self.c.vx_min
        np.maximum(self.sched_x[:, 0], vmin, out=self.sched_x[:, 0])

    # varying entries of the discretised LPV matrices (row * 6 + col); the rest is constant
    _AD_IDX = np.array([0, 1, 3, 7, 9, 19, 21, 24, 25, 30, 31, 26, 32])
    _BD_IDX = np.array([0, 2, 6])

    def _lpv_model(self, x0, u_prev, heading: bool):
        """Ad = I + Ts A(sched), Bd = Ts B(sched) of the thesis LPV form, written in place."""
        has_prev = self.prev_x_pred is not None
        if not self.compiled:
            us, self._pu_sched = self._servo_schedule(u_prev, has_prev)
            try:
                return self._lpv_model_numpy(x0, us, heading)
            finally:
                self._pu_sched = None
        px = self.prev_x_pred if has_prev else self._no_prev[0]
        us, pu = self._sched_in
        kernels.servo_schedule(self.ws.f, self.ws.i, u_prev, self.prev_u_plan if has_prev else self._no_prev[1],
                               has_prev, us, pu)
        kernels.lpv_model(self.ws.f, self.ws.i, x0, us, px, pu, has_prev, heading)

    def _lpv_model_numpy(self, x0, u_prev, heading: bool):
        """Reference implementation of :meth:`_lpv_model`: :func:`model.lpv` (the model's one
        definition) called on the whole horizon's arrays, scaled by Ts, placed into Ad = I + Ts A
        and Bd = Ts B (euler); rk4 / zoh: A, B, c themselves, discretised by
        :func:`model.discretise_arrays`. A test checks it against the kernels."""
        self._schedule(x0, u_prev)
        sx = self.sched_x
        ts, N = self.ts, self.N
        vx, vy, psi = sx[:, 0], sx[:, 1], sx[:, 2]
        d = self.sched_u[:, 0]
        if self._disc != 0:
            Ac, Bc = lpv_matrices(vx, vy, psi, d, self.p)
            cc = np.zeros((N, 6))
            if heading:
                h4, h5 = _heading_arrays(vx, vy, psi)
                Ac[:, 4, 2], Ac[:, 5, 2] = h4, h5
                cc[:, 4], cc[:, 5] = -h4 * psi, -h5 * psi
            self.A[:], self.B[:], self.cvec[:] = model.discretise_arrays(Ac, Bc, cc, ts, self._disc)
            return
        (a00, a01, a03, a11, a13, a31, a33, a40, a41, a50, a51,
         b00, b10, b30) = _lpv_arrays(vx, vy, psi, d, self._P, ts)
        v = self._lpv_vals
        v[0], v[1], v[2], v[3], v[4] = 1.0 + a00, a01, a03, 1.0 + a11, a13
        v[5], v[6], v[7], v[8], v[9], v[10] = a31, 1.0 + a33, a40, a41, a50, a51
        if heading:
            v[11], v[12] = _heading_arrays(vx, vy, psi)          # d X'/d psi, d Y'/d psi
            self.cvec[:, 4] = -ts * v[11] * psi
            self.cvec[:, 5] = -ts * v[12] * psi
            v[11:] *= ts
        self.A.reshape(N, 36)[:, self._AD_IDX] = v.T
        w = self._lpv_bvals
        w[0], w[1], w[2] = b00, b10, b30
        self.B.reshape(N, 12)[:, self._BD_IDX] = w.T

    def _init_lpv_constants(self):
        """Constant entries of Ad, Bd for the LPV formulations."""
        self.A[:] = I6
        self.A[:, 2, 3] = self.ts
        self.B[:] = 0.0
        self.B[:, 0, 1] = self.ts
        self._lpv_vals = np.zeros((13, self.N))
        self._lpv_bvals = np.zeros((3, self.N))

    def _linearise_along(self, xs, us):
        """Ad, Bd of the model linearised along states xs (N, 6) and inputs us (N, 2), discretised
        (written into the model arrays)."""
        xl = xs.copy()
        np.maximum(xl[:, 0], self.c.vx_min, out=xl[:, 0])
        Jx, Ju = jacobians(xl, us, self.p, self.A, self.B)
        if self._disc != 0:
            Ad, Bd, _ = model.discretise_arrays(Jx, Ju, np.zeros((len(xs), 6)), self.ts, self._disc)
            self.A[:], self.B[:] = Ad, Bd
            return self.A, self.B
        Jx *= self.ts
        Jx += I6
        Ju *= self.ts
        return Jx, Ju

    def _ltv_model(self, x0, u_prev):
        if self._servo_on:  # linearised at the servo's angle, not at the last command
            u_prev = np.array([self.ws.servo[0], u_prev[1]])
        if self.compiled:
            return kernels.ltv_model(self.ws.f, self.ws.i, x0, u_prev)
        x = np.asarray(x0, dtype=float).reshape(1, 6).copy()
        x[0, 0] = max(x[0, 0], self.c.vx_min)
        u = np.asarray(u_prev, dtype=float).reshape(1, 2)
        Jx, Ju = jacobians(x, u, self.p)
        f0 = np.array(dynamics(x[0], u[0], self.p))
        c0 = f0 - Jx[0] @ x[0] - Ju[0] @ u[0]
        self._set_affine(Jx[0], Ju[0], c0)

    # ------------------------------------------------------------------ QP
    def _condense(self, x0, u_prev):
        """Free response xf (N+1, 6) and sensitivity G (N, 6, nd) of the prediction:
        x_{i+1} = Ad_i x_i + Bd_i u_i + c_i with u_i = u_prev + sum_{l <= min(i, Nc-1)} du_l."""
        xf = self.xf
        xf[0] = x0
        if self._servo_on:  # the applied steering: the servo's free response from s0
            sv = self.ws.servo
            uf = u_prev[0] + sv[4:] * (sv[0] - u_prev[0])
            drive = self.B[:, :, 0] * uf[:, None] + self.B[:, :, 1] * u_prev[1]
        else:
            drive = np.matmul(self.B, u_prev)
        drive += self.cvec
        drive += self.ws.dist
        S = self._S0
        H = self._servo_H
        for Ai, xi, xn, di, Gi, Gv, Bv in self._cviews:
            np.dot(Ai, xi, out=xn)
            xn += drive[di]
            np.matmul(Ai, S, out=Gi)
            if H is None:
                Gv += Bv
            else:
                Gv += Bv * H[di][None]
            S = Gi
        return xf, self.G

    def _solve_qp(self, x0, u_prev, ref, warm_du):
        """Condense and assemble the QP for the model in (A, B, cvec), solve it; returns
        (z = (w, s) or None, OSQP info)."""
        if self.compiled:
            kernels.assemble(self.ws.f, self.ws.i, x0, u_prev, ref, warm_du)
        else:
            self._assemble_numpy(x0, u_prev, ref, warm_du)
        z, info = self._qp.solve(self._cold_start if self._cold else None)
        if info.rho_updates and self._rho_cap:
            self._cap_rho(z)
        return z, info

    def _assemble_numpy(self, x0, u_prev, ref, warm_du):
        """Reference implementation of the condensing and QP assembly (the kernel's oracle)."""
        N, nd = self.N, self.nd
        xf, G = self._condense(x0, u_prev)
        c = self.c
        Gs = np.multiply(G, self.dscale, out=self.Gs)  # sensitivity to the scaled decisions
        Gf = Gs.reshape(6 * N, nd)
        err = (xf[1:] - ref).ravel()
        GQ = Gf.T * self.qbar2  # 2 G' Q
        P = self.P
        Pw = P[:nd, :nd]
        np.matmul(GQ, Gf, out=Pw)
        Pw += self.rdiag2       # + 2 R (of the scaled increments)
        np.dot(GQ, err, out=self.q[:nd])
        # constraint rows that depend on the prediction
        Mt, b = self.Mt, self.r_dense
        gvx = Gs[:, 0, :]
        gvy = Gs[:, 1, :]
        ratio = c.vy_ratio
        Mt[:nd, b:b + N] = gvx.T
        Mt[:nd, b + N:b + 2 * N] = gvx.T
        Mt[:nd, b + 2 * N:b + 3 * N] = (gvy - ratio * gvx).T
        Mt[:nd, b + 3 * N:b + 4 * N] = (gvy + ratio * gvx).T
        dg = Mt[:nd, b + 4 * N:b + 5 * N]
        dg[:] = gvx.T
        dg[:, 1:] -= gvx[:-1].T
        dg *= 1.0 / self.ts
        Mt[:nd, b + 5 * N:b + 6 * N] = dg
        vx, vy = xf[1:, 0], xf[1:, 1]
        dvx = (vx - xf[:-1, 0]) * (1.0 / self.ts)
        lo, up = self.l, self.u
        lo[b:b + N] = c.vx_min - vx
        up[b + N:b + 2 * N] = c.vx_max - vx
        up[b + 2 * N:b + 3 * N] = ratio * vx - vy
        lo[b + 3 * N:b + 4 * N] = -(vy + ratio * vx)
        lo[b + 4 * N:b + 5 * N] = c.accel_min - dvx
        up[b + 5 * N:b + 6 * N] = c.accel_max - dvx
        d0 = u_prev[0]
        lo[self.r_delta:self.r_dense] = -c.delta_max - d0
        up[self.r_delta:self.r_dense] = c.delta_max - d0
        z0 = self._z0
        z0[:nd] = warm_du.ravel() / self.dscale
        np.take(P.ravel(), self.P_idx, out=self.Px)
        np.take(Mt.ravel(), self.A_idx, out=self.Ax)

    def _finish(self, z, info, u_prev, t0, iters, solve_s, update_s, n_qp):
        """The result of a step from the QP solution z: solved, solved inaccurate, or (time budget or
        iteration cap exhausted) the last iterate; each clipped to the hard limits (increments and
        steering angle); the fallback plan when the QP failed or its solution is not finite."""
        cls = _CLASS_OF.get(info.status_val, FALLBACK)
        if cls is BUDGET and (z is None or (info.iter < MIN_ITERATE_ITERS and info.status_val == _TIME_LIMIT)):
            return self._fallback(info, u_prev, t0, iters, solve_s, update_s, n_qp, BUDGET)
        if cls is not FALLBACK and z is not None:
            # finish clips the plan to the hard limits (|du| <= du_max, |delta| <= delta_max)
            out = np.empty(self._nout)  # du | u_plan | x_pred | |slack|, the arrays of this result
            if self.compiled:
                ok = kernels.finish(self.ws.f, self.ws.i, z, u_prev, out)
            else:
                ok = self._finish_numpy(z, u_prev, out)
            if ok:
                nd, N = self.nd, self.N
                self.prev_du = du = out[:nd].reshape(self.Nc, 2)
                self.prev_u_plan = u_plan = out[nd:nd + 2 * N].reshape(N, 2)
                self.prev_x_pred = x_pred = out[nd + 2 * N:-3].reshape(N + 1, 6)
                self.counts[cls] += 1
                return MPCResult(u_plan[0].copy(), du, u_plan, x_pred, info.status, True, iters, solve_s,
                                 time.perf_counter() - t0, n_qp, update_s, self.c, out[-3:], cls)
        return self._fallback(info, u_prev, t0, iters, solve_s, update_s, n_qp)

    def _finish_numpy(self, z, u_prev, out) -> bool:
        """Reference implementation of kernels.finish: the plan from z into out; False when not finite."""
        N, Nc, nd = self.N, self.Nc, self.nd
        w = np.clip(z[:nd], -1.0, 1.0)  # the hard limits, as kernels.finish holds them
        out[:nd] = w * self.dscale
        u_plan = (u_prev + np.cumsum(out[:nd].reshape(Nc, 2), axis=0)[self._hold])
        np.clip(u_plan[:, 0], -self.c.delta_max, self.c.delta_max, out=u_plan[:, 0])
        out[nd:nd + 2 * N] = u_plan.ravel()
        xp = out[nd + 2 * N:-3].reshape(N + 1, 6)
        xp[:] = self.xf
        xp[1:] += (self.Gs.reshape(6 * N, nd) @ w).reshape(N, 6)
        np.abs(z[nd:], out=out[-3:])
        return math.isfinite(out.sum())

    def _fallback(self, info, u_prev, t0, iters, solve_s, update_s, n_qp, cls=FALLBACK):
        """Documented fallback for a failed QP: the previous plan shifted by one step, clipped to
        the hard input limits; counted in ``qp_failures``. Afterwards the MPC is reset (plan,
        scheduling, OSQP's duals and rho), so a failed QP cannot influence later steps.
        ``cls=BUDGET``: the same plan for a QP the time budget stopped almost at once (counted as
        a budget step, not a failure; no reset: the plan and OSQP's state carry on)."""
        N, nd, c = self.N, self.nd, self.c
        if cls is FALLBACK:
            self.qp_failures += 1
        self.counts[cls] += 1
        du = self.shifted_warm_start().copy()
        u_plan = u_prev + np.cumsum(du, axis=0)[self._hold]
        np.clip(u_plan[:, 0], -c.delta_max, c.delta_max, out=u_plan[:, 0])
        x_pred = self.xf.copy()
        x_pred[1:] += (self.Gs.reshape(6 * N, nd) @ (du.ravel() / self.dscale)).reshape(N, 6)
        if not (math.isfinite(u_plan.sum()) and math.isfinite(x_pred.sum())):
            u_plan[:] = u_prev  # nothing usable: hold the previous input (finite: checked by the core)
            x_pred[:] = self.xf[0]
        if cls is FALLBACK:
            self.reset()
            status = f"fallback: {info.status}"
        else:
            self.prev_du, self.prev_u_plan, self.prev_x_pred = du, u_plan, x_pred
            status = f"{info.status} after {iters} iterations: shifted plan"
        return MPCResult(u_plan[0].copy(), du, u_plan, x_pred, status, cls is not FALLBACK, iters, solve_s,
                         time.perf_counter() - t0, n_qp, update_s, c, np.zeros(3), cls)

    def advance(self, periods: int) -> None:
        """The next step comes ``periods`` control periods after the previous one, not one (a
        real-time tick that was missed, a state predicted over a longer gap): shift the previous
        plan by the extra periods, so the scheduling trajectory and the warm start are aligned by
        elapsed time; the step itself shifts by one more. A gap longer than the control horizon
        leaves nothing of the plan: reset."""
        extra = int(periods) - 1
        if extra <= 0 or self.prev_x_pred is None:
            return
        if extra >= self.Nc:
            self.reset()
            return
        x, u, d = self.prev_x_pred, self.prev_u_plan, self.prev_du
        # new arrays: the previous MPCResult shares its memory with these
        self.prev_x_pred = np.concatenate([x[extra:], np.repeat(x[-1:], extra, axis=0)])
        self.prev_u_plan = np.concatenate([u[extra:], np.repeat(u[-1:], extra, axis=0)])
        self.prev_du = np.concatenate([d[extra:], np.zeros((extra, 2))])

    def shifted_warm_start(self):
        """The previous plan's increments shifted by one step (last one zero)."""
        du = self._warm
        du[:-1] = self.prev_du[1:]
        du[-1] = 0.0
        return du

    # ------------------------------------------------------------------ step
    def step(self, x0, u_prev, ref, servo0=None) -> MPCResult:
        """One control step from state ``x0`` (heading continuous), previous input ``u_prev`` and
        reference states ``ref`` (Np, 6) for the predicted steps 1..Np. ``servo0``: the steering
        servo's angle at the plan's start (``servo_tau`` > 0; default: the previous command's angle)."""
        t0 = time.perf_counter()
        x0 = np.ascontiguousarray(x0, dtype=float)
        u_prev = np.ascontiguousarray(u_prev, dtype=float)
        if self._servo_on:
            self.ws.servo[0] = u_prev[0] if servo0 is None else float(servo0)
        ref = np.ascontiguousarray(ref, dtype=float)
        f = self.formulation
        if f == "lti" and self.operating_point is None:
            raise RuntimeError("lti needs set_operating_point() before its first step")
        if self._fast is not None:
            return self._step_fast(t0, x0, u_prev, ref)
        warm = self.shifted_warm_start()
        if f == "nmpc":
            return self._step_nmpc(x0, u_prev, ref, warm, t0)
        if f == "lpv":
            self._lpv_model(x0, u_prev, heading=True)
        elif f == "lpv-thesis":
            self._lpv_model(x0, u_prev, heading=False)
        elif f == "ltv":
            self._ltv_model(x0, u_prev)
        # lti: matrices fixed at set_operating_point()
        z, info = self._solve_qp(x0, u_prev, ref, warm)
        return self._finish(z, info, u_prev, t0, info.iter, info.solve_time, info.update_time, 1)

    def _step_fast(self, t0, x0, u_prev, ref):
        """``lpv``, ``lpv-thesis``, ``ltv``, ``lti`` with the compiled kernels and OSQP's compiled
        solver: one kernel call for model, condensing and QP assembly (warm start: the shifted
        previous plan), then the solve, and the plan from :meth:`_finish`. Same result as the
        general path; written out because at about 45 us a step, each Python call shows."""
        wsf, wsi, update_vec, update_mat, warm_start, solve, ext, data, model = self._fast
        has_prev = self.prev_x_pred is not None
        px, pu = (self.prev_x_pred, self.prev_u_plan) if has_prev else self._no_prev
        kernels.step_assemble(wsf, wsi, x0, u_prev, ref, px, pu, self.prev_du, has_prev, model)
        q, l, u, Px, Ax, z0 = data
        update_vec(q, l, u)
        update_mat(Px, None, Ax, None)
        if self._cold:
            self._cold_start()
        else:
            warm_start(z0, None)
        solve()
        info = ext.info
        if info.rho_updates and self._rho_cap:
            self._cap_rho(ext.solution.x)
        return self._finish(ext.solution.x, info, u_prev, t0, info.iter, info.solve_time, info.update_time, 1)

    def _rollout(self, x0, u_plan, applied=False):
        """Nonlinear rollout of the controller model (what nmpc's horizon problem uses) under the
        command plan u_plan (through the servo from its angle at the plan's start), or under the
        applied inputs themselves when ``applied``: euler x + Ts f, rk4 one classical RK4 step, zoh
        the exact discretisation of the affine model at each point (kernels.rollout)."""
        N, ts, p = self.N, self.ts, self.p
        if not applied:
            u_plan = self.applied_plan(u_plan, self.ws.servo[0])
        if self.compiled:
            xs = np.empty((N + 1, 6))
            kernels.rollout(self.ws.f, self.ws.i, x0, np.ascontiguousarray(u_plan, dtype=float), xs, False)
            return xs
        xs = np.empty((N + 1, 6))
        xs[0] = x0
        x = tuple(x0)
        vmin = self.c.vx_min
        if self._disc == 1:
            for i in range(N):
                x = _rk4_clamped(*x, float(u_plan[i][0]), float(u_plan[i][1]), ts, vmin, self._P)
                xs[i + 1] = x
            return xs
        if self._disc == 2:
            for i in range(N):
                xi = xs[i:i + 1].copy()
                xi[0, 0] = max(xi[0, 0], vmin)
                ui = np.asarray(u_plan[i], dtype=float).reshape(1, 2)
                Jx, Ju = jacobians(xi, ui, p)
                c0 = np.array(dynamics(xi[0], ui[0], p)) - Jx[0] @ xs[i] - Ju[0] @ ui[0]
                Ad, Bd, cd = model.discretise_arrays(Jx, Ju, c0[None], ts, 2)
                xs[i + 1] = Ad[0] @ xs[i] + Bd[0] @ ui[0] + cd[0]
            return xs
        for i in range(N):
            xe = (max(x[0], vmin),) + x[1:]
            dx = dynamics(xe, u_plan[i], p)
            x = tuple(a + ts * b for a, b in zip(x, dx))
            xs[i + 1] = x
        return xs

    def _step_nmpc(self, x0, u_prev, ref, warm, t0):
        s = self.cfg.mpc
        du = warm
        u_plan = u_prev + np.cumsum(du, axis=0)[self._hold]
        iters, solve_s, update_s, n_qp = 0, 0.0, 0.0, 0
        z = info = None
        ext = self._qp.ext
        settings = ext.get_settings() if (ext is not None and self.budget_s > 0) else None
        for _ in range(s.nmpc_max_iter):
            if settings is not None:  # each QP gets what is left of the step's budget
                left = self.budget_s - (time.perf_counter() - t0)
                if n_qp and left < 0.1 * self.budget_s:
                    break  # no time for another re-linearisation: keep the last plan
                settings.time_limit = max(0.9 * left, 1e-7)  # positive: OSQP refuses 0
                ext.update_settings(settings)
            ua = self.applied_plan(u_plan, self.ws.servo[0])  # (with the servo: what the wheels get)
            if self.compiled:
                kernels.rollout(self.ws.f, self.ws.i, x0, np.ascontiguousarray(ua), self._xs, True)
            else:
                xs = self._rollout(x0, ua, applied=True)
                Ad, Bd = self._linearise_along(xs[:-1], ua)
                self.cvec[:] = (xs[1:] - np.matmul(Ad, xs[:-1, :, None])[:, :, 0]
                                - np.matmul(Bd, ua[:, :, None])[:, :, 0])
            z, info = self._solve_qp(x0, u_prev, ref, du)
            iters += info.iter
            solve_s += info.solve_time
            update_s += info.update_time
            n_qp += 1
            if info.status_val not in _SOLVED or z is None or not math.isfinite(z.sum()):
                break  # failed, or out of time / iterations: _finish decides (iterate or fallback)
            du_new = (z[:self.nd] * self.dscale).reshape(self.Nc, 2)
            u_new = u_prev + np.cumsum(du_new, axis=0)[self._hold]
            change = float(np.max(np.abs(u_new - u_plan)))
            du, u_plan = du_new, u_new
            if change < s.nmpc_tol:
                break
        out = self._finish(z, info, u_prev, t0, iters, solve_s, update_s, n_qp)
        if out.solved:
            # report the nonlinear prediction of the converged plan
            # (with a disturbance estimate the QP's prediction, which holds it, is kept: the rollout has none)
            if not self.ws.dist.any():
                out.x_pred = self._rollout(x0, out.u_plan)
            self.prev_x_pred = out.x_pred
        return out
