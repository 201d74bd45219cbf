"""Compiled kernels of the condensed MPC step (numba); the numpy code in mpc.py is the reference.

Written in numpy, one controller step costs about a hundred small array operations around a QP
that OSQP solves in tens of microseconds, so Python, not OSQP, dominated the step. These kernels
do the same arithmetic in two compiled calls per QP:

- :func:`step_assemble` (``lpv``, ``lpv-thesis``, ``ltv``, ``lti``): the step's model (for the LPV
  forms: scheduling on the shifted previous prediction, A(sched), B(sched) with the heading
  columns and their affine term for ``lpv``, discretised: euler Ad = I + Ts A, Bd = Ts B, or rk4 /
  zoh by model.discretise), the shifted warm start, then :func:`assemble`'s work;
- :func:`assemble` (every formulation, model given): free response and sensitivity of the
  prediction to the scaled increments w = du / du_max, Hessian 2 G'QG + 2R, gradient, the
  prediction-dependent constraint rows and bounds, the warm start, and the gather into OSQP's
  CSC value arrays;
- :func:`finish`: increments, input plan, predicted states and slacks from the QP solution;
- :func:`ltv_model` and :func:`rollout`: the Jacobian linearisation of ``ltv`` and the nonlinear
  rollout plus re-linearisation of ``nmpc``.

The vehicle model is not written here: the kernels call :mod:`av_foundation.model`'s
compiled functions (rhs, lpv, heading, jacobian, rk4_clamped, discretise), the model's one
definition.

All persistent arrays live in one float workspace and one int workspace (:class:`Workspace`);
the MPC holds named numpy views into them, so a kernel call unboxes a handful of arguments
instead of thirty (numba's per-argument cost is about 50 ns). The sensitivity is lower
block-triangular (step i depends on the increments 0..min(i, Nc-1)) and the bicycle model's
Euler Ad has a fixed pattern of structural zeros; the loops skip both (a step whose Ad breaks the
pattern, as the rk4 and zoh discretisations' do, is multiplied in full). Results agree with the
numpy path to rounding (a test checks 1e-9) and are deterministic. ``LPV_MPC_KERNELS=numpy``
selects the numpy path; so does a missing numba. Compiled code is cached on disk (numba ``cache=True``): only the first process
on a machine pays the compilation, a few seconds.
"""
from __future__ import annotations


import numpy as np

from av_foundation import model
from av_foundation.compiled import COMPILED, jit as _jit

# one decision for the model and the kernels (numba present, LPV_MPC_KERNELS not "numpy")
AVAILABLE = COMPILED


# Float workspace parts, in order. Sizes in terms of N (prediction), Nc (control), nz (QP
# variables), m (QP rows), nP / nA (stored values of P / A).
FLOAT_PARTS = ("A", "B", "cvec", "sched_x", "sched_u", "xf", "Gs", "P", "Mt",
               "q", "l", "u", "z0", "Px", "Ax", "vp", "lim", "dscale", "r2", "q2", "servo", "dist", "su_ap")
INT_PARTS = ("dims", "ncols", "hold", "P_idx", "A_idx", "apos")
# the parts' indices, for the kernels: ws[o[F_A]:o[F_A + 1]] is A, flat
(F_A, F_B, F_CVEC, F_SX, F_SU, F_XF, F_GS, F_P, F_MT, F_Q, F_L, F_U, F_Z0, F_PX, F_AX, F_VP, F_LIM,
 F_DSCALE, F_R2, F_Q2, F_SERVO, F_DIST, F_SUAP) = range(len(FLOAT_PARTS))
I_DIMS, I_NCOLS, I_HOLD, I_PIDX, I_AIDX, I_APOS = range(len(INT_PARTS))
N_DIMS = 8  # dims = (N, Nc, nz, m, nP, nA, first delta row, first soft row)
F0 = N_DIMS                        # then the float parts' offsets,
I0 = F0 + len(FLOAT_PARTS) + 1     # the int parts' offsets,
N_HEAD = I0 + len(INT_PARTS) + 1   # all in the int workspace's header ("dims")


def float_shapes(N, Nc, nz, m, nP, nA):
    """Shapes of FLOAT_PARTS: N prediction steps, Nc control steps, nz QP variables, m QP rows,
    nP / nA stored values of P / A."""
    nd = 2 * Nc
    return ((N, 6, 6), (N, 6, 2), (N, 6), (N, 6), (N, 2), (N + 1, 6), (N, 6, nd), (nz, nz), (nz, m),
            (nz,), (m,), (m,), (nz,), (nP,), (nA,), (7,), (8,), (nd,), (nd,), (N, 6), (N + 4,), (6,), (N, 2))


def int_shapes(N, Nc, nP, nA):
    """Shapes of INT_PARTS."""
    return ((N_HEAD,), (N,), (N,), (nP,), (nA,), (6, N, 2 * Nc))


def _offsets(shapes):
    return np.concatenate([[0], np.cumsum([int(np.prod(s)) for s in shapes])]).astype(np.int64)


class Workspace:
    """One float and one int buffer holding every persistent array of an MPC, with named views.

    ``ws.A`` is a (N, 6, 6) numpy view into ``ws.f``; writing into a view writes the buffer the
    kernels read (they find the parts through the offsets in the ``dims`` header, so a call
    allocates nothing). ``apos[k, i, a]`` is the position in ``Ax`` of soft block k, step i,
    increment a. ``vp`` = (m, Iz, Cf, Cr, lf, lr, mu g); ``lim`` = (vx_min, vx_max, Vy ratio,
    accel_min, accel_max, delta_max, Ts, discretisation: its index in model.DISCRETISATIONS);
    ``dims`` = (N, Nc, nz, m, nP, nA, first delta row, first soft row), then the offsets.

    Steering servo (first-order lag tau, ``servo_tau``): ``servo`` = (s0, alpha, beta, on,
    beta alpha^0 .. beta alpha^(N-1)) with s0 the servo's angle at the plan's start, alpha =
    exp(-Ts / tau), beta = tau (1 - alpha) / Ts; ``on`` = 1 when tau > 0. The steering the
    prediction applies in step i is the servo angle's exact mean over the step,
    dbar_i = beta s_i + (1 - beta) c_i with s_{i+1} = alpha s_i + (1 - alpha) c_i (c: commands);
    so the applied steering is u_prev + beta alpha^i (s0 - u_prev) (free) plus, per increment l <= i,
    (1 - beta alpha^(i - l)) du_l. ``dist``: the disturbance's increment per step (Ts times the
    estimated Vx', Vy', yaw rate' disturbance), added to every step's affine term. ``su_ap``:
    the scheduling inputs with the servo (the previous plan's commands, filtered from s0).
    """

    def __init__(self, N, Nc, nz, m, nP, nA, r_delta, r_soft):
        self.f, off = self._buffer(FLOAT_PARTS, float_shapes(N, Nc, nz, m, nP, nA), np.float64)
        self.i, ioff = self._buffer(INT_PARTS, int_shapes(N, Nc, nP, nA), np.int64)
        self.dims[:N_DIMS] = (N, Nc, nz, m, nP, nA, r_delta, r_soft)
        self.dims[F0:I0] = off
        self.dims[I0:N_HEAD] = ioff

    def _buffer(self, names, shapes, dtype):
        off = _offsets(shapes)
        buf = np.zeros(int(off[-1]), dtype=dtype)
        for k, (name, shape) in enumerate(zip(names, shapes)):
            setattr(self, name, buf[off[k]:off[k + 1]].reshape(shape))
        return buf, off


@_jit
def _dims(wi):
    return wi[0], wi[1], wi[2], wi[3], wi[4], wi[5], wi[6], wi[7]


@_jit
def _foff(wi):
    return wi[F0:I0]


@_jit
def _ioff(wi):
    return wi[I0:N_HEAD]


@_jit
def _lpv_model(ws, wi, x0, u_prev, prev_x, prev_u, has_prev, heading):
    N, Nc, nz, m, nP, nA, r_delta, b = _dims(wi)
    o = _foff(wi)
    A = ws[o[F_A]:o[F_A + 1]].reshape((N, 6, 6))
    B = ws[o[F_B]:o[F_B + 1]].reshape((N, 6, 2))
    cvec = ws[o[F_CVEC]:o[F_CVEC + 1]].reshape((N, 6))
    sx = ws[o[F_SX]:o[F_SX + 1]].reshape((N, 6))
    su = ws[o[F_SU]:o[F_SU + 1]].reshape((N, 2))
    vp = ws[o[F_VP]:o[F_VP + 1]]
    ts, vx_min = ws[o[F_LIM] + 6], ws[o[F_LIM]]
    disc = int(ws[o[F_LIM] + 7])
    P = (vp[0], vp[1], vp[2], vp[3], vp[4], vp[5], vp[6])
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
    N, Nc, nz, m, nP, nA, r_delta, b = _dims(wi)
    nd = 2 * Nc
    o = _foff(wi)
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
    io = _ioff(wi)
    ncols = wi[io[I_NCOLS]:io[I_NCOLS + 1]]
    apos = wi[io[I_APOS]:io[I_APOS + 1]].reshape((6, N, nd))
    vx_min, vx_max, ratio, acc_min, acc_max, dmax, ts = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5], lim[6]
    servo = ws[o[F_SERVO]:o[F_SERVO + 1]]
    dist = ws[o[F_DIST]:o[F_DIST + 1]]
    s_on = servo[3] != 0.0
    u0, u1 = u_prev[0], u_prev[1]
    for j in range(6):
        xf[0, j] = x0[j]
    # free response x_{i+1} = Ad x_i + Bd u_prev + c (+ dist) and sensitivity Gs_i = Ad Gs_{i-1} + Bd S
    # (with the servo: the applied steering's free part, and each increment's filtered step)
    for i in range(N):
        Ai, Bi = A[i], B[i]
        uf0 = u0 + servo[4 + i] * (servo[0] - u0) if s_on else u0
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
                    G[r, a] += Bi[r, 0] * dscale[a] * (1.0 - servo[4 + i - a // 2])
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
    # soft rows, one block of N each: Vx lo | Vx hi | Vy hi | Vy lo | Vx' lo | Vx' hi, written
    # straight into OSQP's values (the box, steering and slack entries are constant)
    its = 1.0 / ts
    for i in range(N):
        nc = ncols[i]
        ncp = ncols[i - 1] if i > 0 else 0
        for a in range(nc):
            gvx = Gs[i, 0, a]
            gvy = Gs[i, 1, a]
            Ax[apos[0, i, a]] = gvx
            Ax[apos[1, i, a]] = gvx
            Ax[apos[2, i, a]] = gvy - ratio * gvx
            Ax[apos[3, i, a]] = gvy + ratio * gvx
            dg = gvx
            if a < ncp:
                dg -= Gs[i - 1, 0, a]
            dg *= its
            Ax[apos[4, i, a]] = dg
            Ax[apos[5, i, a]] = dg
        vx, vy = xf[i + 1, 0], xf[i + 1, 1]
        dvx = (vx - xf[i, 0]) * its
        lo[b + i] = vx_min - vx
        up[b + N + i] = vx_max - vx
        up[b + 2 * N + i] = ratio * vx - vy
        lo[b + 3 * N + i] = -(vy + ratio * vx)
        lo[b + 4 * N + i] = acc_min - dvx
        up[b + 5 * N + i] = acc_max - dvx
    for j in range(r_delta, b):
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


MODELS = {"lpv": 0, "lpv-thesis": 1, "ltv": 2, "lti": 3}  # step_assemble's model codes


@_jit
def step_assemble(ws, wi, x0, u_prev, ref, prev_x, prev_u, prev_du, has_prev, model):
    """One step's model and QP, warm-started from prev_du shifted. model: 0 ``lpv`` and 1
    ``lpv-thesis`` (LPV form on the shifted previous prediction, with / without the heading
    columns), 2 ``ltv`` (Jacobian at the state and last input), 3 ``lti`` (the model already in
    the workspace)."""
    if model <= 2:
        us, pu = _servo_schedule(ws, wi, u_prev, prev_u, has_prev)
        if model <= 1:
            _lpv_model(ws, wi, x0, us, prev_x, pu, has_prev, model == 0)
        else:
            ltv_model(ws, wi, x0, us)
    _assemble(ws, wi, x0, u_prev, ref, prev_du, True)


@_jit
def _servo_schedule(ws, wi, u_prev, prev_u, has_prev):
    """The inputs the model is scheduled / linearised on: without the servo (u_prev, prev_u)
    themselves; with it, (s0, a_prev) and the previous plan's commands shifted by one step and
    filtered by the servo from s0 (in su_ap, at the index the shifted plan is read from)."""
    N = wi[0]
    o = _foff(wi)
    servo = ws[o[F_SERVO]:o[F_SERVO + 1]]
    if servo[3] == 0.0:
        return u_prev, prev_u
    us = np.empty(2)
    us[0], us[1] = servo[0], u_prev[1]
    if not has_prev:
        return us, prev_u
    ap = ws[o[F_SUAP]:o[F_SUAP + 1]].reshape((N, 2))
    s, alpha, beta = servo[0], servo[1], servo[2]
    ap[0, 0], ap[0, 1] = prev_u[0, 0], prev_u[0, 1]
    for i in range(N - 1):  # step i of the new plan reads prev_u[i + 1]: the command c_i
        c = prev_u[i + 1, 0]
        ap[i + 1, 0] = beta * s + (1.0 - beta) * c
        ap[i + 1, 1] = prev_u[i + 1, 1]
        s = alpha * s + (1.0 - alpha) * c
    return us, ap


@_jit
def servo_schedule(ws, wi, u_prev, prev_u, has_prev, us_out, pu_out):
    """:func:`_servo_schedule` into us_out (2,) and pu_out (N, 2) (for the general path and tests)."""
    us, pu = _servo_schedule(ws, wi, u_prev, prev_u, has_prev)
    us_out[0], us_out[1] = us[0], us[1]
    for i in range(pu.shape[0]):
        pu_out[i, 0], pu_out[i, 1] = pu[i, 0], pu[i, 1]


@_jit
def lpv_model(ws, wi, x0, u_prev, prev_x, prev_u, has_prev, heading):
    """Only the scheduling and the LPV model (for tests and diagnostics)."""
    _lpv_model(ws, wi, x0, u_prev, prev_x, prev_u, has_prev, heading)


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
    """out = du (Nc, 2) | u_plan (Np, 2) | x_pred (Np + 1, 6) | |slack| (3), from z = (w, s).

    The hard limits hold exactly, not only to OSQP's tolerance (eps_abs on the scaled increments)
    nor only for a converged QP: the increments are taken with |w| <= 1 (the prediction too) and
    the planned steering with |delta| <= delta_max. z itself is not changed.
    Returns False when any of them is not finite (the caller then uses its fallback plan)."""
    N, Nc, nz, m, nP, nA, r_delta, b = _dims(wi)
    nd = 2 * Nc
    o = _foff(wi)
    xf = ws[o[F_XF]:o[F_XF + 1]].reshape((N + 1, 6))
    Gs = ws[o[F_GS]:o[F_GS + 1]].reshape((N, 6, nd))
    dscale = ws[o[F_DSCALE]:o[F_DSCALE + 1]]
    dmax = ws[o[F_LIM] + 5]
    io = _ioff(wi)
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


@_jit
def _linearise_point(ws, wi, Ad, Bd, cd, vx, vy, psi, r, d, a, xa, clamp_affine, S):
    """(Ad, Bd, cd) (6 x 6, 6 x 2, 6: row i of the model arrays, or scratch) of the affine model
    x' = df/dx x + df/du u + (f - df/dx xa - df/du u) at (x, u) with Vx clamped to vx_min (xa: the
    state itself, clamped when clamp_affine), discretised: euler Ad = I + Ts df/dx, Bd = Ts df/du,
    c = Ts (f - df/dx xa - df/du u); rk4 / zoh by model.discretise_into with the caller's scratch S (4, 6, 9),
    allocated once per step, not per point. f and df/dx, df/du from model.rhs and model.jacobian."""
    o = _foff(wi)
    vp = ws[o[F_VP]:o[F_VP + 1]]
    ts, vx_min = ws[o[F_LIM] + 6], ws[o[F_LIM]]
    disc = int(ws[o[F_LIM] + 7])
    P = (vp[0], vp[1], vp[2], vp[3], vp[4], vp[5], vp[6])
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
    N = wi[0]
    o = _foff(wi)
    A = ws[o[F_A]:o[F_A + 1]].reshape((N, 6, 6))
    B = ws[o[F_B]:o[F_B + 1]].reshape((N, 6, 2))
    cvec = ws[o[F_CVEC]:o[F_CVEC + 1]].reshape((N, 6))
    S = np.empty((4, 6, 9)) if int(ws[o[F_LIM] + 7]) != 0 else np.empty((1, 1, 1))  # rk4 / zoh scratch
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
    N, Nc, nz, m, nP, nA, r_delta, b = _dims(wi)
    o = _foff(wi)
    vp = ws[o[F_VP]:o[F_VP + 1]]
    ts, vx_min = ws[o[F_LIM] + 6], ws[o[F_LIM]]
    disc = int(ws[o[F_LIM] + 7])
    P = (vp[0], vp[1], vp[2], vp[3], vp[4], vp[5], vp[6])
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
