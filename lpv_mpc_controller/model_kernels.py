"""Compiled kernels of the step's model (numba): the LPV form, the Jacobian linearisation, nmpc's rollout.

- :func:`lpv_model` (``lpv``, ``lpv-thesis``): scheduling on the shifted previous prediction (the
  first point: the state), A(sched), B(sched) with, for ``lpv``, the heading columns and their
  affine term, discretised: euler Ad = I + Ts A, Bd = Ts B (model.lpv's entries scaled by Ts), or
  rk4 / zoh by model.discretise;
- :func:`ltv_model` (``ltv``): one Jacobian linearisation at the state and last input;
- :func:`rollout` (``nmpc``): the nonlinear rollout of the controller model and, on request, the
  re-linearisation along it.

They write the model arrays (A, B, cvec) of the workspace (:mod:`lpv_mpc_controller.workspace`),
which :func:`lpv_mpc_controller.kernels.step_assemble` and ``assemble`` condense. The vehicle
model is not written here: the kernels call :mod:`av_foundation.model`'s compiled functions
(rhs, lpv, heading, jacobian, rk4_clamped, discretise), the model's one definition. The numpy
reference of each is in :mod:`lpv_mpc_controller.mpc_numpy` and :mod:`lpv_mpc_controller.mpc`.
"""
from __future__ import annotations

import numpy as np

from av_foundation import model
from av_foundation.compiled import jit as _jit
from lpv_mpc_controller.qp_layout import LIM_DISC, LIM_TS, LIM_VX_MIN
from lpv_mpc_controller.workspace import F_A, F_B, F_CVEC, F_LIM, F_SU, F_SX, D_N, foff, params


@_jit
def _lpv_model(ws, wi, x0, u_prev, prev_x, prev_u, has_prev, heading):
    N = wi[D_N]
    o = foff(wi)
    A = ws[o[F_A]:o[F_A + 1]].reshape((N, 6, 6))
    B = ws[o[F_B]:o[F_B + 1]].reshape((N, 6, 2))
    cvec = ws[o[F_CVEC]:o[F_CVEC + 1]].reshape((N, 6))
    sx = ws[o[F_SX]:o[F_SX + 1]].reshape((N, 6))
    su = ws[o[F_SU]:o[F_SU + 1]].reshape((N, 2))
    lim = ws[o[F_LIM]:o[F_LIM + 1]]
    ts, vx_min, disc = lim[LIM_TS], lim[LIM_VX_MIN], int(lim[LIM_DISC])
    P = params(ws, o)
    if disc != 0:  # rk4 / zoh: the continuous A, B, c of each step, then model.discretise
        Ac, Bc, cc = np.zeros((6, 6)), np.zeros((6, 2)), np.zeros(6)
        Ac[2, 3] = 1.0
        Bc[0, 1] = 1.0
        scratch = np.empty((4, 6, 9))
    for i in range(N):
        # scheduling: the previous prediction shifted by one step; the first point is the state
        if has_prev and i > 0:
            for j in range(6):
                sx[i, j] = prev_x[i + 1, j]
        else:
            for j in range(6):
                sx[i, j] = x0[j]
        if has_prev:
            k = i + 1 if i < N - 1 else N - 1
            su[i, 0] = prev_u[k, 0]
            su[i, 1] = prev_u[k, 1]
        else:
            su[i, 0] = u_prev[0]
            su[i, 1] = u_prev[1]
        if sx[i, 0] < vx_min:
            sx[i, 0] = vx_min
        vx, vy, psi, d = sx[i, 0], sx[i, 1], sx[i, 2], su[i, 0]
        if disc != 0:
            _lpv_continuous(vx, vy, psi, d, P, heading, Ac, Bc, cc)
            model.discretise_into(Ac, Bc, cc, ts, disc, A[i], B[i], cvec[i], scratch)
            continue
        # euler: Ad = I + Ts A(sched), Bd = Ts B(sched): model.lpv's entries scaled by Ts
        (a00, a01, a03, a11, a13, a31, a33, a40, a41, a50, a51,
         b00, b10, b30) = model.lpv(vx, vy, psi, d, P, ts)
        A[i, 0, 0] = 1.0 + a00
        A[i, 0, 1] = a01
        A[i, 0, 3] = a03
        A[i, 1, 1] = 1.0 + a11
        A[i, 1, 3] = a13
        A[i, 3, 1] = a31
        A[i, 3, 3] = 1.0 + a33
        A[i, 4, 0] = a40
        A[i, 4, 1] = a41
        A[i, 5, 0] = a50
        A[i, 5, 1] = a51
        if heading:
            h4, h5 = model.heading(vx, vy, psi)  # d X'/d psi, d Y'/d psi
            cvec[i, 4] = -ts * h4 * psi
            cvec[i, 5] = -ts * h5 * psi
            A[i, 4, 2] = h4 * ts
            A[i, 5, 2] = h5 * ts
        B[i, 0, 0] = b00
        B[i, 1, 0] = b10
        B[i, 3, 0] = b30


@_jit
def _lpv_continuous(vx, vy, psi, d, P, heading, Ac, Bc, cc):
    """The continuous LPV model at a scheduling point into Ac, Bc, cc (their constant entries
    A[2, 3] = B[0, 1] = 1 and the zeros set by the caller): model.lpv with h = 1, and for
    ``lpv`` the heading columns and their affine term."""
    (a00, a01, a03, a11, a13, a31, a33, a40, a41, a50, a51,
     b00, b10, b30) = model.lpv(vx, vy, psi, d, P, 1.0)
    Ac[0, 0] = a00
    Ac[0, 1] = a01
    Ac[0, 3] = a03
    Ac[1, 1] = a11
    Ac[1, 3] = a13
    Ac[3, 1] = a31
    Ac[3, 3] = a33
    Ac[4, 0] = a40
    Ac[4, 1] = a41
    Ac[5, 0] = a50
    Ac[5, 1] = a51
    if heading:
        h4, h5 = model.heading(vx, vy, psi)
        Ac[4, 2] = h4
        Ac[5, 2] = h5
        cc[4] = -h4 * psi
        cc[5] = -h5 * psi
    Bc[0, 0] = b00
    Bc[1, 0] = b10
    Bc[3, 0] = b30



@_jit
def lpv_model(ws, wi, x0, u_prev, prev_x, prev_u, has_prev, heading):
    """Only the scheduling and the LPV model (for tests and diagnostics)."""
    _lpv_model(ws, wi, x0, u_prev, prev_x, prev_u, has_prev, heading)


@_jit
def _linearise_point(ws, wi, Ad, Bd, cd, vx, vy, psi, r, d, a, xa, clamp_affine, S):
    """(Ad, Bd, cd) (6 x 6, 6 x 2, 6: row i of the model arrays, or scratch) of the affine model
    x' = df/dx x + df/du u + (f - df/dx xa - df/du u) at (x, u) with Vx clamped to vx_min (xa: the
    state itself, clamped when clamp_affine), discretised: euler Ad = I + Ts df/dx, Bd = Ts df/du,
    c = Ts (f - df/dx xa - df/du u); rk4 / zoh by model.discretise_into with the caller's scratch S (4, 6, 9),
    allocated once per step, not per point. f and df/dx, df/du from model.rhs and model.jacobian."""
    o = foff(wi)
    lim = ws[o[F_LIM]:o[F_LIM + 1]]
    ts, vx_min, disc = lim[LIM_TS], lim[LIM_VX_MIN], int(lim[LIM_DISC])
    P = params(ws, o)
    vxl = vx if vx >= vx_min else vx_min
    f = model.rhs(vxl, vy, psi, r, d, a, P)
    (j00, j01, j03, j10, j11, j13, j30, j31, j33, j40, j41, j42, j50, j51, j52,
     ju00, ju10, ju30) = model.jacobian(vxl, vy, psi, r, d, P)
    J = Ad  # df/dx is built here, then turned into Ad (euler: I + Ts df/dx below)
    for k in range(6):
        for j in range(6):
            J[k, j] = 0.0
    J[0, 0] = j00
    J[0, 1] = j01
    J[0, 3] = j03
    J[1, 0] = j10
    J[1, 1] = j11
    J[1, 3] = j13
    J[2, 3] = 1.0
    J[3, 0] = j30
    J[3, 1] = j31
    J[3, 3] = j33
    J[4, 0] = j40
    J[4, 1] = j41
    J[4, 2] = j42
    J[5, 0] = j50
    J[5, 1] = j51
    J[5, 2] = j52
    xa0 = xa[0] if (xa[0] >= vx_min or not clamp_affine) else vx_min
    for k in range(6):
        s = f[k]
        for j in range(6):
            xj = xa0 if j == 0 else xa[j]
            s -= J[k, j] * xj
            if disc == 0:
                J[k, j] = (1.0 if j == k else 0.0) + ts * J[k, j]
        Bd[k, 0] = 0.0
        Bd[k, 1] = 0.0
        cd[k] = s
    hb = ts if disc == 0 else 1.0  # euler: Bd = Ts df/du written at once; else df/du itself
    Bd[0, 0] = hb * ju00
    Bd[0, 1] = hb
    Bd[1, 0] = hb * ju10
    Bd[3, 0] = hb * ju30
    cd[0] -= ju00 * d + a
    cd[1] -= ju10 * d
    cd[3] -= ju30 * d
    if disc == 0:
        for k in range(6):
            cd[k] *= ts
    else:  # in place: discretise reads all of (A, B, c) before it writes
        model.discretise_into(J, Bd, cd, ts, disc, J, Bd, cd, S)


@_jit
def ltv_model(ws, wi, x0, u_prev):
    """``ltv``: one linearisation at the current state and last input, for the whole horizon."""
    N = wi[D_N]
    o = foff(wi)
    A = ws[o[F_A]:o[F_A + 1]].reshape((N, 6, 6))
    B = ws[o[F_B]:o[F_B + 1]].reshape((N, 6, 2))
    cvec = ws[o[F_CVEC]:o[F_CVEC + 1]].reshape((N, 6))
    S = np.empty((4, 6, 9)) if int(ws[o[F_LIM] + LIM_DISC]) != 0 else np.empty((1, 1, 1))  # rk4 / zoh scratch
    _linearise_point(ws, wi, A[0], B[0], cvec[0], x0[0], x0[1], x0[2], x0[3], u_prev[0], u_prev[1], x0, True, S)
    for i in range(1, N):
        for k in range(36):
            ws[o[F_A] + 36 * i + k] = ws[o[F_A] + k]
        for k in range(12):
            ws[o[F_B] + 12 * i + k] = ws[o[F_B] + k]
        for k in range(6):
            ws[o[F_CVEC] + 6 * i + k] = ws[o[F_CVEC] + k]


@_jit
def rollout(ws, wi, x0, u_plan, xs, linearise):
    """``nmpc``: the rollout xs (Np + 1, 6) of the controller model under u_plan (Vx clamped to
    vx_min inside f) and, when ``linearise``, (Ad, Bd, c) linearised along it with
    c_i = x_{i+1} - Ad x_i - Bd u_i, i.e. the affine term on the unclamped states. The step of
    the rollout follows the discretisation: euler x + Ts f(x, u); rk4 one classical RK4 step of
    f; zoh the exact discretisation of the affine model at (x_i, u_i) applied to (x_i, u_i)
    (exponential Euler: exact for the frozen model, like zoh in the other formulations)."""
    N = wi[D_N]
    o = foff(wi)
    lim = ws[o[F_LIM]:o[F_LIM + 1]]
    ts, vx_min, disc = lim[LIM_TS], lim[LIM_VX_MIN], int(lim[LIM_DISC])
    P = params(ws, o)
    A = ws[o[F_A]:o[F_A + 1]].reshape((N, 6, 6))
    B = ws[o[F_B]:o[F_B + 1]].reshape((N, 6, 2))
    cvec = ws[o[F_CVEC]:o[F_CVEC + 1]].reshape((N, 6))
    if disc == 2 and not linearise:  # the point's model, without touching the model arrays
        Ad, Bd, cd = np.empty((6, 6)), np.empty((6, 2)), np.empty(6)
    S = np.empty((4, 6, 9)) if disc != 0 else np.empty((1, 1, 1))  # discretisation scratch, once per rollout
    for j in range(6):
        xs[0, j] = x0[j]
    for i in range(N):
        vx, vy, psi, r = xs[i, 0], xs[i, 1], xs[i, 2], xs[i, 3]
        d, a = u_plan[i, 0], u_plan[i, 1]
        if linearise:
            Ad, Bd, cd = A[i], B[i], cvec[i]
            _linearise_point(ws, wi, Ad, Bd, cd, vx, vy, psi, r, d, a, xs[i], False, S)
        elif disc == 2:
            _linearise_point(ws, wi, Ad, Bd, cd, vx, vy, psi, r, d, a, xs[i], False, S)
        if disc == 2:
            for k in range(6):
                s = cd[k] + Bd[k, 0] * d + Bd[k, 1] * a
                for j in range(6):
                    s += Ad[k, j] * xs[i, j]
                xs[i + 1, k] = s
            continue
        if disc == 1:
            x1 = model.rk4_clamped(xs[i, 0], vy, psi, r, xs[i, 4], xs[i, 5], d, a, ts, vx_min, P)
            for k in range(6):
                xs[i + 1, k] = x1[k]
            if linearise:
                for k in range(6):
                    s = xs[i + 1, k] - B[i, k, 0] * d - B[i, k, 1] * a
                    for j in range(6):
                        s -= A[i, k, j] * xs[i, j]
                    cvec[i, k] = s
            continue
        vxe = vx if vx >= vx_min else vx_min
        f0, f1, f2, f3, f4, f5 = model.rhs(vxe, vy, psi, r, d, a, P)
        xs[i + 1, 0] = vx + ts * f0
        xs[i + 1, 1] = vy + ts * f1
        xs[i + 1, 2] = psi + ts * f2
        xs[i + 1, 3] = r + ts * f3
        xs[i + 1, 4] = xs[i, 4] + ts * f4
        xs[i + 1, 5] = xs[i, 5] + ts * f5
