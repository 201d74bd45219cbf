"""Compiled kernels of the condensed MPC step (numba); the numpy code in mpc_numpy.py is the reference.

Written in numpy, one controller step costs about a hundred small array operations around a QP
that OSQP solves in tens of microseconds, so Python, not OSQP, dominated the step. These kernels
do the same arithmetic in two compiled calls per QP:

- :func:`step_assemble` (every formulation with a kernel code, ``MODEL_*``: ``lpv``,
  ``lpv-thesis``, ``ltv``, ``lti``): the step's model (:mod:`lpv_mpc_controller.model_kernels`),
  the shifted warm start, then :func:`assemble`'s work;
- :func:`assemble` (the model given: ``nmpc`` after its rollout): free response and sensitivity
  of the prediction to the scaled increments w = du / du_max, Hessian 2 G'QG + 2R, gradient, the
  prediction-dependent constraint rows and bounds, the warm start, and the gather into OSQP's
  CSC value arrays (for a dense solver also the dense Hessian and rows: workspace ``P``, ``Ad``);
- :func:`finish`: increments, input plan, predicted states and slacks from the QP solution.

Where each row family lives, and each soft family's row and bound, come from the QP layout
(:mod:`lpv_mpc_controller.qp_layout`: the ``rows`` and ``apos`` parts, ``soft_coefficients``,
``soft_bounds``); the arrays from the workspace (:mod:`lpv_mpc_controller.workspace`). The
sensitivity is lower block-triangular (step i depends on the increments 0..min(i, Nc-1)) and the
bicycle model's Euler Ad has a fixed pattern of structural zeros; the loops skip both (a step
whose Ad breaks the pattern, as the rk4 and zoh discretisations' do, is multiplied in full).
Results agree with the numpy path to rounding (a test checks 1e-9) and are deterministic.
``LPV_MPC_KERNELS=numpy`` selects the numpy path; so does a missing numba. Compiled code is cached
on disk (numba ``cache=True``): only the first process on a machine pays the compilation, a few
seconds.
"""
from __future__ import annotations


import numpy as np

from av_foundation.compiled import COMPILED, jit as _jit
from lpv_mpc_controller.model_kernels import _lpv_model, ltv_model
from lpv_mpc_controller.qp_layout import (LIM_DELTA_MAX, LIM_TS, LIM_VY_RATIO, N_SOFT, ROW_DELTA, ROW_SOFT,
                                          SOFT_LOWER, soft_bounds, soft_coefficients)
from lpv_mpc_controller.workspace import (D_DENSE, F_A, F_AD, F_AX, F_B, F_CVEC, F_DIST, F_DSCALE, F_GS, F_L,
                                          F_LIM, F_P, F_PX, F_Q, F_Q2, F_R2, F_SERVO, F_SUAP, F_U, F_XF, F_Z0,
                                          I_APOS, I_HOLD, I_NCOLS, I_ROWS, D_N, SV_ALPHA, SV_BETA, SV_ON, SV_POW, SV_S0, dims, foff, ioff)

# one decision for the model and the kernels (numba present, LPV_MPC_KERNELS not "numpy")
AVAILABLE = COMPILED
# step_assemble's model codes (formulations.Formulation.kernel_code)
MODEL_LPV, MODEL_LPV_THESIS, MODEL_LTV, MODEL_LTI = range(4)


@_jit
def _off_pattern(Ai):
    """True when Ad has a non-zero outside the bicycle model's pattern (rows Vx', Vy', r' on
    columns Vx, Vy, r; psi' on r; X', Y' on Vx, Vy, psi; ones on the diagonal)."""
    for r in (0, 1, 3):
        if Ai[r, 2] != 0.0 or Ai[r, 4] != 0.0 or Ai[r, 5] != 0.0:
            return True
    if Ai[2, 0] != 0.0 or Ai[2, 1] != 0.0 or Ai[2, 4] != 0.0 or Ai[2, 5] != 0.0:
        return True
    for r in (4, 5):
        if Ai[r, 3] != 0.0 or Ai[r, 9 - r] != 0.0:
            return True
    return False


@_jit
def _assemble(ws, wi, x0, u_prev, ref, warm, shift_warm):
    N, Nc, nz, m = dims(wi)
    nd = 2 * Nc
    o = foff(wi)
    A = ws[o[F_A]:o[F_A + 1]].reshape((N, 6, 6))
    B = ws[o[F_B]:o[F_B + 1]].reshape((N, 6, 2))
    cvec = ws[o[F_CVEC]:o[F_CVEC + 1]].reshape((N, 6))
    xf = ws[o[F_XF]:o[F_XF + 1]].reshape((N + 1, 6))
    Gs = ws[o[F_GS]:o[F_GS + 1]].reshape((N, 6, nd))
    q = ws[o[F_Q]:o[F_Q + 1]]
    lo = ws[o[F_L]:o[F_L + 1]]
    up = ws[o[F_U]:o[F_U + 1]]
    z0 = ws[o[F_Z0]:o[F_Z0 + 1]]
    Px = ws[o[F_PX]:o[F_PX + 1]]
    Ax = ws[o[F_AX]:o[F_AX + 1]]
    lim = ws[o[F_LIM]:o[F_LIM + 1]]
    dscale = ws[o[F_DSCALE]:o[F_DSCALE + 1]]
    r2 = ws[o[F_R2]:o[F_R2 + 1]]
    q2 = ws[o[F_Q2]:o[F_Q2 + 1]].reshape((N, 6))
    io = ioff(wi)
    ncols = wi[io[I_NCOLS]:io[I_NCOLS + 1]]
    apos = wi[io[I_APOS]:io[I_APOS + 1]].reshape((N_SOFT, N, nd))
    rows = wi[io[I_ROWS]:io[I_ROWS + 1]]
    ratio, dmax, ts = lim[LIM_VY_RATIO], lim[LIM_DELTA_MAX], lim[LIM_TS]
    servo = ws[o[F_SERVO]:o[F_SERVO + 1]]
    dist = ws[o[F_DIST]:o[F_DIST + 1]]
    s_on = servo[SV_ON] != 0.0
    u0, u1 = u_prev[0], u_prev[1]
    for j in range(6):
        xf[0, j] = x0[j]
    # free response x_{i+1} = Ad x_i + Bd u_prev + c (+ dist) and sensitivity Gs_i = Ad Gs_{i-1} + Bd S
    # (with the servo: the applied steering's free part, and each increment's filtered step)
    for i in range(N):
        Ai, Bi = A[i], B[i]
        uf0 = u0 + servo[SV_POW + i] * (servo[SV_S0] - u0) if s_on else u0
        for r in range(6):
            s = cvec[i, r] + Bi[r, 0] * uf0 + Bi[r, 1] * u1 + dist[r]
            for j in range(6):
                s += Ai[r, j] * xf[i, j]
            xf[i + 1, r] = s
        nc = ncols[i]
        ncp = ncols[i - 1] if i > 0 else 0
        G = Gs[i]
        if i > 0:
            Gp = Gs[i - 1]
            if _off_pattern(Ai):
                for r in range(6):
                    for a in range(ncp):
                        s = 0.0
                        for j in range(6):
                            s += Ai[r, j] * Gp[j, a]
                        G[r, a] = s
            else:
                for a in range(ncp):
                    g0, g1, g2, g3, g4, g5 = Gp[0, a], Gp[1, a], Gp[2, a], Gp[3, a], Gp[4, a], Gp[5, a]
                    G[0, a] = Ai[0, 0] * g0 + Ai[0, 1] * g1 + Ai[0, 3] * g3
                    G[1, a] = Ai[1, 0] * g0 + Ai[1, 1] * g1 + Ai[1, 3] * g3
                    G[2, a] = Ai[2, 2] * g2 + Ai[2, 3] * g3
                    G[3, a] = Ai[3, 0] * g0 + Ai[3, 1] * g1 + Ai[3, 3] * g3
                    G[4, a] = Ai[4, 0] * g0 + Ai[4, 1] * g1 + Ai[4, 2] * g2 + Ai[4, 4] * g4
                    G[5, a] = Ai[5, 0] * g0 + Ai[5, 1] * g1 + Ai[5, 2] * g2 + Ai[5, 5] * g5
        for r in range(6):
            for a in range(ncp, nc):
                G[r, a] = 0.0
            for a in range(nc):
                if s_on and a % 2 == 0:
                    G[r, a] += Bi[r, 0] * dscale[a] * (1.0 - servo[SV_POW + i - a // 2])
                else:
                    G[r, a] += Bi[r, a % 2] * dscale[a]
    # Hessian 2 Gs'Q Gs + 2 R and gradient, written straight into OSQP's values: the upper
    # triangle in CSC, column a holding rows 0..a at a (a + 1) / 2 (the slack diagonal after it
    # is constant); P[c, a] = P[a, c], so it is accumulated as the lower triangle's row a
    for k in range(nd * (nd + 1) // 2):
        Px[k] = 0.0
    for a in range(nd):
        q[a] = 0.0
    for i in range(N):
        nc = ncols[i]
        g0, g1, g2, g3, g4, g5 = Gs[i, 0], Gs[i, 1], Gs[i, 2], Gs[i, 3], Gs[i, 4], Gs[i, 5]
        w0, w1, w2, w3, w4, w5 = q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3], q2[i, 4], q2[i, 5]
        e0 = w0 * (xf[i + 1, 0] - ref[i, 0])
        e1 = w1 * (xf[i + 1, 1] - ref[i, 1])
        e2 = w2 * (xf[i + 1, 2] - ref[i, 2])
        e3 = w3 * (xf[i + 1, 3] - ref[i, 3])
        e4 = w4 * (xf[i + 1, 4] - ref[i, 4])
        e5 = w5 * (xf[i + 1, 5] - ref[i, 5])
        for a in range(nc):
            q[a] += g0[a] * e0 + g1[a] * e1 + g2[a] * e2 + g3[a] * e3 + g4[a] * e4 + g5[a] * e5
            h0, h1, h2 = w0 * g0[a], w1 * g1[a], w2 * g2[a]
            h3, h4, h5 = w3 * g3[a], w4 * g4[a], w5 * g5[a]
            base = a * (a + 1) // 2
            for c in range(a + 1):  # one pass over the row for all six states of step i
                Px[base + c] += h0 * g0[c] + h1 * g1[c] + h2 * g2[c] + h3 * g3[c] + h4 * g4[c] + h5 * g5[c]
    for a in range(nd):
        Px[a * (a + 1) // 2 + a] += r2[a]
    dense = wi[D_DENSE] != 0  # a dense solver (qp_daqp): the symmetric w block and the rows in P, Ad
    H = ws[o[F_P]:o[F_P + 1]].reshape((nz, nz))
    Ad = ws[o[F_AD]:o[F_AD + 1]].reshape((m - nd, nz))
    if dense:
        for a in range(nd):
            base = a * (a + 1) // 2
            for c in range(a + 1):
                H[a, c] = Px[base + c]
                H[c, a] = Px[base + c]
    # the soft families' rows (qp_layout.SOFT: soft_coefficients of the predicted Vx, Vy, Vx') and
    # bounds (soft_bounds, on each family's side), written straight into OSQP's values (the box,
    # steering and slack entries are constant)
    its = 1.0 / ts
    for i in range(N):
        nc = ncols[i]
        ncp = ncols[i - 1] if i > 0 else 0
        for a in range(nc):
            gvx = Gs[i, 0, a]
            dg = gvx  # Vx' = (Vx_{i+1} - Vx_i) / Ts
            if a < ncp:
                dg -= Gs[i - 1, 0, a]
            dg *= its
            coef = soft_coefficients(gvx, Gs[i, 1, a], dg, ratio)
            for k in range(N_SOFT):
                Ax[apos[k, i, a]] = coef[k]
            if dense:
                for k in range(N_SOFT):
                    Ad[rows[ROW_SOFT + k] - nd + i, a] = coef[k]
        vx = xf[i + 1, 0]
        bound = soft_bounds(vx, xf[i + 1, 1], (vx - xf[i, 0]) * its, lim)
        for k in range(N_SOFT):
            if SOFT_LOWER[k]:
                lo[rows[ROW_SOFT + k] + i] = bound[k]
            else:
                up[rows[ROW_SOFT + k] + i] = bound[k]
    for j in range(rows[ROW_DELTA], rows[ROW_DELTA + 1]):  # the steering angle's hard rows
        lo[j] = -dmax - u0
        up[j] = dmax - u0
    # warm start in scaled units (the shifted previous plan when shift_warm)
    for j in range(Nc):
        jj = j + 1 if shift_warm else j
        w0, w1 = (warm[jj, 0], warm[jj, 1]) if jj < Nc else (0.0, 0.0)
        z0[2 * j] = w0 / dscale[2 * j]
        z0[2 * j + 1] = w1 / dscale[2 * j + 1]
    for j in range(nd, nz):
        z0[j] = 0.0


@_jit
def step_assemble(ws, wi, x0, u_prev, ref, prev_x, prev_u, prev_du, has_prev, model):
    """One step's model and QP, warm-started from prev_du shifted. model: MODEL_LPV and
    MODEL_LPV_THESIS (LPV form on the shifted previous prediction, with / without the heading
    columns), MODEL_LTV (Jacobian at the state and last input), MODEL_LTI (the model already in
    the workspace)."""
    if model != MODEL_LTI:
        us, pu = _servo_schedule(ws, wi, u_prev, prev_u, has_prev)
        if model == MODEL_LTV:
            ltv_model(ws, wi, x0, us)
        else:
            _lpv_model(ws, wi, x0, us, prev_x, pu, has_prev, model == MODEL_LPV)
    _assemble(ws, wi, x0, u_prev, ref, prev_du, True)


@_jit
def _servo_schedule(ws, wi, u_prev, prev_u, has_prev):
    """The inputs the model is scheduled / linearised on: without the servo (u_prev, prev_u)
    themselves; with it, (s0, a_prev) and the previous plan's commands shifted by one step and
    filtered by the servo from s0 (in su_ap, at the index the shifted plan is read from)."""
    N = wi[D_N]
    o = foff(wi)
    servo = ws[o[F_SERVO]:o[F_SERVO + 1]]
    if servo[SV_ON] == 0.0:
        return u_prev, prev_u
    us = np.empty(2)
    us[0], us[1] = servo[SV_S0], u_prev[1]
    if not has_prev:
        return us, prev_u
    ap = ws[o[F_SUAP]:o[F_SUAP + 1]].reshape((N, 2))
    s, alpha, beta = servo[SV_S0], servo[SV_ALPHA], servo[SV_BETA]
    ap[0, 0], ap[0, 1] = prev_u[0, 0], prev_u[0, 1]
    for i in range(N - 1):  # step i of the new plan reads prev_u[i + 1]: the command c_i
        c = prev_u[i + 1, 0]
        ap[i + 1, 0] = beta * s + (1.0 - beta) * c
        ap[i + 1, 1] = prev_u[i + 1, 1]
        s = alpha * s + (1.0 - alpha) * c
    return us, ap


@_jit
def servo_schedule(ws, wi, u_prev, prev_u, has_prev, us_out, pu_out):
    """:func:`_servo_schedule` into us_out (2,) and pu_out (N, 2) (for MPC._lpv_model and tests)."""
    us, pu = _servo_schedule(ws, wi, u_prev, prev_u, has_prev)
    us_out[0], us_out[1] = us[0], us[1]
    for i in range(pu.shape[0]):
        pu_out[i, 0], pu_out[i, 1] = pu[i, 0], pu[i, 1]


@_jit
def assemble(ws, wi, x0, u_prev, ref, warm):
    """Condensing and QP assembly for the model already in the workspace (warm start: warm)."""
    _assemble(ws, wi, x0, u_prev, ref, warm, False)


@_jit
def _clip1(v, lim):
    """v clipped to [-lim, lim]; a NaN stays NaN (the caller's finiteness check sees it)."""
    if v > lim:
        return lim
    if v < -lim:
        return -lim
    return v


@_jit
def finish(ws, wi, z, u_prev, out):
    """out = du (Nc, 2) | u_plan (Np, 2) | x_pred (Np + 1, 6) | |slack| (nz - nd), from z = (w, s)
    (QPLayout.out_*).

    The hard limits hold exactly, not only to OSQP's tolerance (eps_abs on the scaled increments)
    nor only for a converged QP: the increments are taken with |w| <= 1 (the prediction too) and
    the planned steering with |delta| <= delta_max. z itself is not changed.
    Returns False when any of them is not finite (the caller then uses its fallback plan)."""
    N, Nc, nz, m = dims(wi)
    nd = 2 * Nc
    o = foff(wi)
    xf = ws[o[F_XF]:o[F_XF + 1]].reshape((N + 1, 6))
    Gs = ws[o[F_GS]:o[F_GS + 1]].reshape((N, 6, nd))
    dscale = ws[o[F_DSCALE]:o[F_DSCALE + 1]]
    dmax = ws[o[F_LIM] + LIM_DELTA_MAX]
    io = ioff(wi)
    hold = wi[io[I_HOLD]:io[I_HOLD + 1]]
    du = out[:nd]
    u_plan = out[nd:nd + 2 * N]
    x_pred = out[nd + 2 * N:nd + 2 * N + 6 * (N + 1)]
    slack = out[nd + 2 * N + 6 * (N + 1):]
    for j in range(nd):
        du[j] = _clip1(z[j], 1.0) * dscale[j]
    c0, c1 = u_prev[0], u_prev[1]
    for i in range(N):  # u_i = u_prev + sum of du_0..du_hold[i], hold[i] = min(i, Nc - 1)
        if i == 0 or hold[i] != hold[i - 1]:
            c0 += du[2 * hold[i]]
            c1 += du[2 * hold[i] + 1]
        u_plan[2 * i] = _clip1(c0, dmax)
        u_plan[2 * i + 1] = c1
    for j in range(6):
        x_pred[j] = xf[0, j]
    for i in range(N):
        nc = 2 * (hold[i] + 1)
        for r in range(6):
            s = xf[i + 1, r]
            for a in range(nc):
                s += Gs[i, r, a] * _clip1(z[a], 1.0)
            x_pred[6 * (i + 1) + r] = s
    for k in range(nz - nd):
        slack[k] = abs(z[nd + k])
    for k in range(out.shape[0]):
        if not np.isfinite(out[k]):
            return False
    return True
