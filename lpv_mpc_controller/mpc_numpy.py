"""The MPC's numpy code: the reference path of the step (the kernels' oracle and their fallback
without numba) and what is numpy in both paths (lti's fixed model, the servo's applied plan).

:class:`NumpyReference` is a base of :class:`lpv_mpc_controller.mpc.MPC`: the same arithmetic as
the compiled kernels (:mod:`lpv_mpc_controller.kernels`, :mod:`lpv_mpc_controller.model_kernels`)
on the same workspace views, written with numpy: the LPV model on the scheduling trajectory, the
linearisation and rollout of ``nmpc``, the condensing, the QP assembly (the soft rows from the
layout's table, :data:`lpv_mpc_controller.qp_layout.SOFT`, and its ``soft_coefficients`` /
``soft_bounds`` taken uncompiled on arrays) and the plan from a solution. ``compiled=False`` (or
``LPV_MPC_KERNELS=numpy``, or a missing numba) runs it; tests check it against the kernels to 1e-9.
"""
from __future__ import annotations

import math

import numpy as np

from av_foundation import model
from av_foundation.linearisation import jacobians, lpv_matrices
from av_foundation.model import dynamics
from lpv_mpc_controller.qp_layout import LIM_VY_RATIO, ROW_DELTA, SOFT, soft_bounds, soft_coefficients
from lpv_mpc_controller.workspace import SV_ALPHA, SV_BETA, SV_POW, SV_S0

I6 = np.eye(6)
_RK4, _ZOH = (model.DISCRETISATIONS.index(d) for d in ("rk4", "zoh"))
_lpv_arrays = model.vectorised(model.lpv)
_heading_arrays = model.vectorised(model.heading)
_rk4_clamped = model.vectorised(model.rk4_clamped)
_soft_coefficients = model.vectorised(soft_coefficients)
_soft_bounds = model.vectorised(soft_bounds)


class NumpyReference:
    """The numpy twins of the kernels, as methods of the MPC (its views: A, B, cvec, xf, Gs, P,
    Mt, q, l, u, Px, Ax, ...)."""

    # varying entries of the discretised LPV matrices (row * 6 + col); the rest is constant
    _AD_IDX = np.array([0, 1, 3, 7, 9, 19, 21, 24, 25, 30, 31, 26, 32])
    _BD_IDX = np.array([0, 2, 6])

    def _init_numpy(self):
        """The numpy path's own buffers (the arrays are allocated once and updated in place)."""
        N, Nc, nd = self.N, self.Nc, self.nd
        self.G = np.zeros((N, 6, nd))    # sensitivity of x_{i+1} to the increments du
        self._S0 = np.zeros((6, nd))
        self._pu_sched = None  # the previous plan _schedule reads when the servo filters it
        # per-step views used by _condense
        self._cviews = [(self.A[i], self.xf[i], self.xf[i + 1], i, self.G[i],
                         self.G[i].reshape(6, Nc, 2)[:, :self.k_active[i], :], self.B[i][:, None, :])
                        for i in range(N)]

    def _init_lpv_constants(self):
        """Constant entries of Ad, Bd for the LPV formulations."""
        self.A[:] = I6
        self.A[:, 2, 3] = self.ts
        self.B[:] = 0.0
        self.B[:, 0, 1] = self.ts
        self._lpv_vals = np.zeros((13, self.N))
        self._lpv_bvals = np.zeros((3, self.N))

    # ------------------------------------------------------------------ models
    def applied_plan(self, u_plan, s0):
        """The inputs the prediction applies for the command plan u_plan (N, 2): steering filtered by the
        servo from its angle s0 (mean over each step), acceleration as commanded; u_plan itself when
        the servo is off."""
        if not self._servo_on:
            return u_plan
        sv = self.ws.servo
        alpha, beta = sv[SV_ALPHA], sv[SV_BETA]
        out = np.array(u_plan, dtype=float)
        s = float(s0)
        for i in range(out.shape[0]):
            c = out[i, 0]
            out[i, 0] = beta * s + (1.0 - beta) * c
            s = alpha * s + (1.0 - alpha) * c
        return out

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

    def _servo_schedule(self, u_prev, has_prev):
        """Reference of kernels.servo_schedule: (u to linearise at, previous plan to schedule on)."""
        pu = self.prev_u_plan if has_prev else self._no_prev[1]
        if not self._servo_on:
            return u_prev, pu
        s0 = self.ws.servo[SV_S0]
        us = np.array([s0, u_prev[1]])
        if not has_prev:
            return us, pu
        ap = pu.copy()
        ap[1:] = self.applied_plan(pu[1:], s0)
        return us, ap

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

    def _lpv_model_numpy(self, x0, u_prev, heading: bool):
        """Reference implementation of model_kernels.lpv_model: :func:`model.lpv` (the model's one
        definition) called on the whole horizon's arrays, scaled by Ts, placed into Ad = I + Ts A
        and Bd = Ts B (euler); rk4 / zoh: A, B, c themselves, discretised by
        :func:`model.discretise_arrays`."""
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

    def _ltv_model_numpy(self, x0, u_prev):
        """Reference of model_kernels.ltv_model: the Jacobian at the state (Vx clamped) and u_prev."""
        x = np.asarray(x0, dtype=float).reshape(1, 6).copy()
        x[0, 0] = max(x[0, 0], self.c.vx_min)
        u = np.asarray(u_prev, dtype=float).reshape(1, 2)
        Jx, Ju = jacobians(x, u, self.p)
        f0 = np.array(dynamics(x[0], u[0], self.p))
        c0 = f0 - Jx[0] @ x[0] - Ju[0] @ u[0]
        self._set_affine(Jx[0], Ju[0], c0)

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

    def _relinearise_numpy(self, x0, ua):
        """Reference of model_kernels.rollout(linearise=True): roll out under the applied inputs
        ua, linearise along the rollout, affine term c_i = x_{i+1} - Ad x_i - Bd u_i."""
        xs = self._rollout_numpy(x0, ua)
        Ad, Bd = self._linearise_along(xs[:-1], ua)
        self.cvec[:] = (xs[1:] - np.matmul(Ad, xs[:-1, :, None])[:, :, 0]
                        - np.matmul(Bd, ua[:, :, None])[:, :, 0])

    def _rollout_numpy(self, x0, u_plan):
        """Reference of model_kernels.rollout: the nonlinear rollout under the applied inputs."""
        N, ts, p = self.N, self.ts, self.p
        xs = np.empty((N + 1, 6))
        xs[0] = x0
        x = tuple(x0)
        vmin = self.c.vx_min
        if self._disc == _RK4:
            for i in range(N):
                x = _rk4_clamped(*x, float(u_plan[i][0]), float(u_plan[i][1]), ts, vmin, self._P)
                xs[i + 1] = x
            return xs
        if self._disc == _ZOH:
            for i in range(N):
                xi = xs[i:i + 1].copy()
                xi[0, 0] = max(xi[0, 0], vmin)
                ui = np.asarray(u_plan[i], dtype=float).reshape(1, 2)
                Jx, Ju = jacobians(xi, ui, p)
                c0 = np.array(dynamics(xi[0], ui[0], p)) - Jx[0] @ xs[i] - Ju[0] @ ui[0]
                Ad, Bd, cd = model.discretise_arrays(Jx, Ju, c0[None], ts, _ZOH)
                xs[i + 1] = Ad[0] @ xs[i] + Bd[0] @ ui[0] + cd[0]
            return xs
        for i in range(N):
            xe = (max(x[0], vmin),) + x[1:]
            dx = dynamics(xe, u_plan[i], p)
            x = tuple(a + ts * b for a, b in zip(x, dx))
            xs[i + 1] = x
        return xs

    # ------------------------------------------------------------------ QP
    def _condense(self, x0, u_prev):
        """Free response xf (N+1, 6) and sensitivity G (N, 6, nd) of the prediction:
        x_{i+1} = Ad_i x_i + Bd_i u_i + c_i with u_i = u_prev + sum_{l <= min(i, Nc-1)} du_l."""
        xf = self.xf
        xf[0] = x0
        if self._servo_on:  # the applied steering: the servo's free response from s0
            sv = self.ws.servo
            uf = u_prev[0] + sv[SV_POW:] * (sv[SV_S0] - u_prev[0])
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

    def _assemble_numpy(self, x0, u_prev, ref, warm_du):
        """Reference implementation of the condensing and QP assembly (kernels.assemble)."""
        N, nd, L = self.N, self.nd, self.layout
        xf, G = self._condense(x0, u_prev)
        Gs = np.multiply(G, self.dscale, out=self.Gs)  # sensitivity to the scaled decisions
        Gf = Gs.reshape(6 * N, nd)
        err = (xf[1:] - ref).ravel()
        GQ = Gf.T * self.qbar2  # 2 G' Q
        P = self.P
        Pw = P[:nd, :nd]
        np.matmul(GQ, Gf, out=Pw)
        Pw += self.rdiag2       # + 2 R (of the scaled increments)
        np.dot(GQ, err, out=self.q[:nd])
        # the soft families' rows and bounds (qp_layout.SOFT) from the predicted Vx, Vy, Vx'
        lim, its = self.ws.lim, 1.0 / self.ts
        gvx = Gs[:, 0, :]
        gacc = gvx.copy()  # Vx' = (Vx_{i+1} - Vx_i) / Ts
        gacc[1:] -= gvx[:-1]
        gacc *= its
        coef = _soft_coefficients(gvx, Gs[:, 1, :], gacc, lim[LIM_VY_RATIO])
        vx = xf[1:, 0]
        bound = _soft_bounds(vx, xf[1:, 1], (vx - xf[:-1, 0]) * its, lim)
        Mt, lo, up = self.Mt, self.l, self.u
        for k, fam in enumerate(SOFT):
            rows = L.soft_rows(k)
            Mt[:nd, rows] = coef[k].T
            (lo if fam.lower else up)[rows] = bound[k]
        d0, dmax = u_prev[0], self.c.delta_max
        delta = L.rows(ROW_DELTA)
        lo[delta] = -dmax - d0
        up[delta] = dmax - d0
        z0 = self._z0
        z0[:nd] = warm_du.ravel() / self.dscale
        np.take(P.ravel(), self.P_idx, out=self.Px)
        np.take(Mt.ravel(), self.A_idx, out=self.Ax)
        if self.dense:  # DAQP's rows after the box (qp_daqp); P is already dense
            self.ws.Ad[:] = Mt[:, nd:].T

    def _finish_numpy(self, z, u_prev, out) -> bool:
        """Reference implementation of kernels.finish: the plan from z into out; False when not finite."""
        N, Nc, nd, L = self.N, self.Nc, self.nd, self.layout
        w = np.clip(z[:nd], -1.0, 1.0)  # the hard limits, as kernels.finish holds them
        du = out[L.out_du]
        du[:] = w * self.dscale
        u_plan = (u_prev + np.cumsum(du.reshape(Nc, 2), axis=0)[self._hold])
        np.clip(u_plan[:, 0], -self.c.delta_max, self.c.delta_max, out=u_plan[:, 0])
        out[L.out_u] = u_plan.ravel()
        xp = out[L.out_x].reshape(N + 1, 6)
        xp[:] = self.xf
        xp[1:] += (self.Gs.reshape(6 * N, nd) @ w).reshape(N, 6)
        np.abs(z[L.slack_cols], out=out[L.out_slack])
        return math.isfinite(out.sum())
