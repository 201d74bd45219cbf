"""Condensed MPC controllers: lpv (default), lpv-thesis, ltv, lti and nmpc, on one QP.

All formulations share one QP (:mod:`lpv_mpc_controller.qp_layout`): decisions are the input
increments du over the control horizon Nc (thesis 4.3-4.7, state augmented with the previous
input) plus one slack per soft constraint group; the prediction over Np steps is the discretised
model x_{i+1} = Ad_i x_i + Bd_i u_i + c_i. The formulations (:mod:`lpv_mpc_controller.formulations`,
chosen once from ``ControllerConfig.formulation``) differ only in where the continuous model of
each step (A_i, B_i, c_i) comes from; ``MPCSettings.discretisation`` says how it is discretised
(euler, the thesis's: Ad = I + Ts A; rk4; zoh, exact: :func:`model.discretise`, docs/prediction.md).

A step: the formulation's model, the condensing and the QP assembly (one compiled call,
:func:`kernels.step_assemble`, for a formulation with a kernel code; else the model, then
:func:`kernels.assemble`), then the solver (:mod:`lpv_mpc_controller.qp_solver`: update, warm
start, solve), then the plan (:func:`kernels.finish`). ``nmpc`` repeats model, assembly and solve
along the nonlinear rollout of its plan until the plan converges.

The solver (``MPCSettings.qp_solver``: OSQP, or DAQP on the QP's dense form) is set up once;
afterwards only values are updated in place (fixed sparsity). Solves are warm-started: OSQP from
the shifted previous plan, DAQP from the previous QP's active set. A QP that fails is counted and answered by the
shifted previous plan (documented fallback), never by a NaN or an exception.

The arithmetic around the solver runs in compiled kernels (numba) when numba is installed; the
numpy methods (:mod:`lpv_mpc_controller.mpc_numpy`, ``*_numpy``) are the reference implementation
and the fallback, and a test checks they agree.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from av_foundation import model
from av_foundation.params import ControllerConfig
from lpv_mpc_controller import kernels, model_kernels
from lpv_mpc_controller.formulations import formulation
from lpv_mpc_controller.mpc_numpy import NumpyReference
from lpv_mpc_controller.qp_daqp import DaqpSolver
from lpv_mpc_controller.qp_layout import SLACKS, QPLayout, limits_vector
from lpv_mpc_controller.qp_solver import BUDGET, CONVERGED, FALLBACK, SOLVED, STATUS_CLASSES, OsqpSolver, QPResult
from lpv_mpc_controller.workspace import D_DENSE, SV_ALPHA, SV_BETA, SV_ON, SV_POW, SV_S0, Workspace


@dataclass(slots=True)
class MPCResult:
    """One controller step. ``u`` is the command to apply: (delta [rad], a [m/s^2])."""
    u: np.ndarray
    du_plan: np.ndarray          # (Nc, 2) planned increments
    u_plan: np.ndarray           # (Np, 2) planned inputs
    x_pred: np.ndarray           # (Np + 1, 6) predicted states, x_pred[0] = current state
    status: str                  # the solver's status of the last QP, or "fallback: ..."
    solved: bool                 # False when the fallback plan was used (a plan of this step's QP otherwise)
    qp_iterations: int           # solver iterations (summed over NMPC re-linearisations)
    qp_solve_s: float            # the solver's own solve time (summed)
    step_s: float                # the whole step: model evaluation, condensing, update, solve
    n_qp: int = 1                # QPs solved in this step (NMPC: re-linearisations)
    qp_update_s: float = 0.0     # the solver's data update incl. KKT refactorisation (summed)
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
            **{f"soft_{name}": float(self.slack[k]) for k, name in enumerate(SLACKS)},
        }
    slack: np.ndarray = field(default_factory=lambda: np.zeros(len(SLACKS)))  # soft Vx, Vy, accel violations
    status_class: str = SOLVED   # solved | inaccurate (OSQP_SOLVED_INACCURATE) | budget (time budget or
    #                              iteration cap ran out: the best iterate, clipped to the hard limits) | fallback


class MPC(NumpyReference):
    """A condensed MPC of one formulation. Call :meth:`step` once per control period."""

    def __init__(self, cfg: ControllerConfig, operating_point=None, *, compiled: bool | None = None,
                 realtime: bool = False):
        """``compiled``: use the numba kernels (default: when numba is available). ``realtime``:
        enforce the wall-clock time budget (``time_budget`` x Ts) inside the solver; without it a
        step is bounded by the iteration cap alone and its result does not depend on the
        machine's load (offline runs, PSO, lock-step)."""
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
        self.formulation = cfg.formulation  # the configuration's string
        self.form = formulation(cfg.formulation)  # its properties (formulations.Formulation)
        self.qp_failures = 0  # running count over the MPC's life (fallback steps)
        self.counts = dict.fromkeys(STATUS_CLASSES, 0)  # running count of each step's status class
        self.realtime = bool(realtime)
        self.budget_s = s.time_budget * s.ts if realtime else 0.0  # per-step wall-clock budget (0: none)
        self._build_qp()
        self._diag_s = (np.arange(self.nd, self.nz), np.arange(self.nd, self.nz))
        self.set_weights(cfg.weights)
        self.operating_point = None
        if self.form.schedules_lpv:
            self._init_lpv_constants()
        if self.form.fixed_model and operating_point is not None:
            self.set_operating_point(*operating_point)
        self.reset()
        self._bind_fast()
        if self.compiled:
            self._warm_up()

    def _bind_fast(self):
        """Choose the step's calls: the one compiled call for model, condensing and QP
        (``kernels.step_assemble``) for a formulation with a kernel code, and the solver's calls
        (call again after setting ``_qp.ext``; None selects OSQP's public API)."""
        self._fused = self.compiled and self.form.kernel_code is not None
        self._qp.bind()

    def _warm_up(self):
        """Call each kernel of this formulation once on the workspace, so that loading (or, on a
        machine's first run, compiling) the compiled code happens here and not in the first
        control period. Only per-step parts of the workspace are written; they are recomputed
        at every step (the model only by a formulation that rebuilds it at every step)."""
        N, Nc = self.N, self.Nc
        x0 = np.zeros(6)
        x0[0] = max(self.c.vx_min, 1.0)
        u0, ref, du = np.zeros(2), np.zeros((N, 6)), np.zeros((Nc, 2))
        ws = self.ws
        if self._fused:
            px, pu = self._no_prev
            kernels.step_assemble(ws.f, ws.i, x0, u0, ref, px, pu, du, False, self.form.kernel_code)
        else:
            if self.form.iterates:
                model_kernels.rollout(ws.f, ws.i, x0, np.zeros((N, 2)), np.empty((N + 1, 6)), True)
            kernels.assemble(ws.f, ws.i, x0, u0, ref, du)
        kernels.finish(ws.f, ws.i, np.zeros(self.nz), u0, np.empty(self.layout.n_out))

    # ------------------------------------------------------------------ setup
    def _build_qp(self):
        """The workspace, the QP's constant data and the solver, from the QP layout
        (:class:`qp_layout.QPLayout`: row families, slack signs, offsets, sparsity)."""
        N, Nc = self.N, self.Nc
        L = self.layout = QPLayout(N, Nc)
        self.nd, self.nz, self.m, self.k_active = L.nd, L.nz, L.m, L.k_active
        nd = self.nd
        ws = self.ws = Workspace(L)
        self.P_idx, self.A_idx, self.ncols, self._hold = ws.P_idx, ws.A_idx, ws.ncols, ws.hold
        # named views into the workspace (the arrays the kernels and the numpy path share)
        for name in ("A", "B", "cvec", "sched_x", "sched_u", "xf", "Gs", "P", "Mt", "q", "l", "u",
                     "Px", "Ax", "dscale", "r2", "q2"):
            setattr(self, name, getattr(ws, name))
        self._z0 = ws.z0
        c = self.c
        ws.vp[:] = self._P
        ws.lim[:] = limits_vector(c, self.ts, self._disc)
        self.dscale[:] = np.tile([c.ddelta_max, c.daccel_max], Nc)
        self._init_servo(self.cfg.mpc.servo_tau)
        L.constant_entries(self.Mt, c.ddelta_max)
        A = L.constraint_matrix(self.Mt)
        self.P[:nd, :nd] = np.eye(nd)
        self.P[nd:, nd:] = np.eye(L.n_slack)
        P = L.hessian(self.P)
        self.Ax[:] = self.Mt.ravel()[L.A_idx]  # constant entries; the rest is written at every step
        L.initial_bounds(self.l, self.u)
        self.dense = self.cfg.mpc.qp_solver == "daqp"  # the QP's dense form (workspace P, Ad) for DAQP
        if self.dense:
            ws.dims[D_DENSE] = 1
            ws.Ad[:] = self.Mt[:, nd:].T  # the constant entries (steering rows, slack signs)
            self._qp = DaqpSolver(self.cfg.mpc, self.budget_s, L.slack_cols)
            self._qp.setup(self.P, self.q, ws.Ad, self.l, self.u, self._z0)
        else:
            self._qp = OsqpSolver(self.cfg.mpc, self.budget_s, L.slack_cols)
            self._qp.setup(P, self.q, A, self.l, self.u, self.Px, self.Ax, self._z0)
        self.solver = self._qp.solver  # the osqp.OSQP or daqp.Model instance
        self._no_prev = (np.zeros((N + 1, 6)), np.zeros((N, 2)))
        self._xs = np.empty((N + 1, 6))  # nmpc's rollout between re-linearisations
        self._sched_in = (np.zeros(2), np.zeros((N, 2)))  # MPC._lpv_model: servo_schedule's output
        self._warm = np.zeros((Nc, 2))
        self._init_numpy()

    def _init_servo(self, tau):
        """Constants of the steering servo the prediction assumes (first-order lag ``tau``, 0: none).

        With the servo, the road-wheel angle the model sees in step i is the servo angle's exact mean
        over the step (ZOH command c_i): dbar_i = beta s_i + (1 - beta) c_i, s_{i+1} = alpha s_i +
        (1 - alpha) c_i, alpha = exp(-Ts / tau), beta = tau (1 - alpha) / Ts, from the servo's angle s0
        at the plan's start. It is linear in the increments, so only the free response and the
        sensitivity change (workspace.Workspace)."""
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
        sv[SV_ALPHA], sv[SV_BETA], sv[SV_ON] = alpha, beta, 1.0
        sv[SV_POW:] = beta * alpha ** np.arange(N)
        # numpy path: the factor of each increment's effect on step i's applied input (steering:
        # its filtered step 1 - beta alpha^(i - l); acceleration: 1)
        self._servo_H = []
        for i in range(N):
            k = self.k_active[i]
            h = np.ones((k, 2))
            h[:, 0] = 1.0 - sv[SV_POW + i - np.arange(k)]
            self._servo_H.append(h)

    def set_disturbance(self, d):
        """The estimated additive disturbance (Vx', Vy', yaw rate') [m/s^2, m/s^2, rad/s^2], held over
        the horizon: Ts d enters every step's affine term (None or zeros: off)."""
        dist = self.ws.dist
        dist[:] = 0.0
        if d is not None:
            dist[0], dist[1], dist[3] = self.ts * d[0], self.ts * d[1], self.ts * d[2]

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
        self.Px[self.layout.n_pw:] = 2.0 * self.cfg.mpc.slack_weight  # its values, after the w block
        self.weights = weights

    def reset(self, u_prev=None):
        """Forget the previous plan (scheduling falls back to the current state, warm start zero)
        and the solver's duals and step size rho (restored at the next solve), so nothing of an
        earlier step carries over. The running counts (``qp_failures``, ``counts``) are kept."""
        self.prev_x_pred = None
        self.prev_u_plan = None
        self.prev_du = np.zeros((self.Nc, 2))
        self._qp.reset()

    # ------------------------------------------------------------------ models
    def _lpv_model(self, x0, u_prev, heading: bool):
        """The LPV formulations' model on the scheduling trajectory (the previous prediction
        shifted by one step), written in place: model_kernels.lpv_model or its numpy twin."""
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
        model_kernels.lpv_model(self.ws.f, self.ws.i, x0, us, px, pu, has_prev, heading)

    def _ltv_model(self, x0, u_prev):
        """``ltv``'s model: one linearisation at the state and the last input (with the servo: at
        the servo's angle, not at the last command)."""
        if self._servo_on:
            u_prev = np.array([self.ws.servo[SV_S0], u_prev[1]])
        if self.compiled:
            return model_kernels.ltv_model(self.ws.f, self.ws.i, x0, u_prev)
        self._ltv_model_numpy(x0, u_prev)

    def _rollout(self, x0, u_plan, applied=False):
        """Nonlinear rollout of the controller model (what nmpc's horizon problem uses) under the
        command plan u_plan (through the servo from its angle at the plan's start), or under the
        applied inputs themselves when ``applied``: euler x + Ts f, rk4 one classical RK4 step, zoh
        the exact discretisation of the affine model at each point (model_kernels.rollout)."""
        if not applied:
            u_plan = self.applied_plan(u_plan, self.ws.servo[SV_S0])
        if not self.compiled:
            return self._rollout_numpy(x0, u_plan)
        xs = np.empty((self.N + 1, 6))
        model_kernels.rollout(self.ws.f, self.ws.i, x0, np.ascontiguousarray(u_plan, dtype=float), xs, False)
        return xs

    # ------------------------------------------------------------------ QP
    def _assemble(self, x0, u_prev, ref, warm_du):
        """Condense and assemble the QP for the model in (A, B, cvec)."""
        if self.compiled:
            kernels.assemble(self.ws.f, self.ws.i, x0, u_prev, ref, warm_du)
        else:
            self._assemble_numpy(x0, u_prev, ref, warm_du)

    def _solve(self) -> QPResult:
        """Send the assembled QP to the solver, warm start (cold after a reset), solve."""
        qp = self._qp
        qp.update()
        qp.warm_start()
        return qp.solve()

    def _finish(self, r: QPResult, u_prev, t0, iters, solve_s, update_s, n_qp):
        """The result of a step from the QP result r: solved, solved inaccurate, or (time budget or
        iteration cap exhausted) the last iterate; each clipped to the hard limits (increments and
        steering angle); the fallback plan when the QP failed or its solution is not finite."""
        if r.usable:
            L = self.layout
            # finish clips the plan to the hard limits (|du| <= du_max, |delta| <= delta_max)
            out = np.empty(L.n_out)  # du | u_plan | x_pred | |slack|, the arrays of this result
            if self.compiled:
                ok = kernels.finish(self.ws.f, self.ws.i, r.x, u_prev, out)
            else:
                ok = self._finish_numpy(r.x, u_prev, out)
            if ok:
                N = self.N
                self.prev_du = du = out[L.out_du].reshape(self.Nc, 2)
                self.prev_u_plan = u_plan = out[L.out_u].reshape(N, 2)
                self.prev_x_pred = x_pred = out[L.out_x].reshape(N + 1, 6)
                self.counts[r.status_class] += 1
                return MPCResult(u_plan[0].copy(), du, u_plan, x_pred, r.status, True, iters, solve_s,
                                 time.perf_counter() - t0, n_qp, update_s, self.c, out[L.out_slack], r.status_class)
            return self._fallback(r, u_prev, t0, iters, solve_s, update_s, n_qp)
        cls = BUDGET if r.status_class is BUDGET else FALLBACK
        return self._fallback(r, u_prev, t0, iters, solve_s, update_s, n_qp, cls)

    def _fallback(self, r, u_prev, t0, iters, solve_s, update_s, n_qp, cls=FALLBACK):
        """Documented fallback for a failed QP: the previous plan shifted by one step, clipped to
        the hard input limits; counted in ``qp_failures``. Afterwards the MPC is reset (plan,
        scheduling, the solver's duals and rho), so a failed QP cannot influence later steps.
        ``cls=BUDGET``: the same plan for a QP the time budget stopped almost at once (counted as
        a budget step, not a failure; no reset: the plan and the solver's state carry on)."""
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
            status = f"fallback: {r.status}"
        else:
            self.prev_du, self.prev_u_plan, self.prev_x_pred = du, u_plan, x_pred
            status = f"{r.status} after {iters} iterations: shifted plan"
        return MPCResult(u_plan[0].copy(), du, u_plan, x_pred, status, cls is not FALLBACK, iters, solve_s,
                         time.perf_counter() - t0, n_qp, update_s, c, np.zeros(self.layout.n_slack), cls)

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
            self.ws.servo[SV_S0] = u_prev[0] if servo0 is None else float(servo0)
        ref = np.ascontiguousarray(ref, dtype=float)
        form = self.form
        if form.fixed_model and self.operating_point is None:
            raise RuntimeError(f"{form.name} needs set_operating_point() before its first step")
        if form.iterates:
            return self._step_iterated(x0, u_prev, ref, t0)
        if self._fused:  # model, condensing and QP in one compiled call (warm start: the shifted plan)
            has_prev = self.prev_x_pred is not None
            px, pu = (self.prev_x_pred, self.prev_u_plan) if has_prev else self._no_prev
            kernels.step_assemble(self.ws.f, self.ws.i, x0, u_prev, ref, px, pu, self.prev_du, has_prev,
                                  form.kernel_code)
        else:
            form.linearise(self, x0, u_prev)
            self._assemble(x0, u_prev, ref, self.shifted_warm_start())
        r = self._solve()
        return self._finish(r, u_prev, t0, r.iterations, r.solve_s, r.update_s, 1)

    def _step_iterated(self, x0, u_prev, ref, t0):
        """``nmpc``: roll out the plan (warm start: the shifted previous plan), linearise along the
        rollout, solve; repeat until the input plan changes by less than nmpc_tol, nmpc_max_iter
        QPs, or (real time) too little of the step's budget is left for another QP."""
        s = self.cfg.mpc
        du = self.shifted_warm_start()
        u_plan = u_prev + np.cumsum(du, axis=0)[self._hold]
        iters, solve_s, update_s, n_qp = 0, 0.0, 0.0, 0
        r = None
        set_limit = self._qp.time_limit_setter() if self.budget_s > 0 else None
        for _ in range(s.nmpc_max_iter):
            if set_limit is not None:  # each QP gets what is left of the step's budget
                left = self.budget_s - (time.perf_counter() - t0)
                if n_qp and left < 0.1 * self.budget_s:
                    break  # no time for another re-linearisation: keep the last plan
                set_limit(0.9 * left)
            ua = self.applied_plan(u_plan, self.ws.servo[SV_S0])  # (with the servo: what the wheels get)
            if self.compiled:
                model_kernels.rollout(self.ws.f, self.ws.i, x0, np.ascontiguousarray(ua), self._xs, True)
            else:
                self._relinearise_numpy(x0, ua)
            self._assemble(x0, u_prev, ref, du)
            r = self._solve()
            iters += r.iterations
            solve_s += r.solve_s
            update_s += r.update_s
            n_qp += 1
            z = r.x
            if r.status_class not in CONVERGED or z is None or not math.isfinite(z.sum()):
                break  # failed, or out of time / iterations: _finish decides (iterate or fallback)
            du_new = (z[:self.nd] * self.dscale).reshape(self.Nc, 2)
            u_new = u_prev + np.cumsum(du_new, axis=0)[self._hold]
            change = float(np.max(np.abs(u_new - u_plan)))
            du, u_plan = du_new, u_new
            if change < s.nmpc_tol:
                break
        out = self._finish(r, u_prev, t0, iters, solve_s, update_s, n_qp)
        if out.solved:
            # report the nonlinear prediction of the converged plan
            # (with a disturbance estimate the QP's prediction, which holds it, is kept: the rollout has none)
            if not self.ws.dist.any():
                out.x_pred = self._rollout(x0, out.u_plan)
            self.prev_x_pred = out.x_pred
        return out
