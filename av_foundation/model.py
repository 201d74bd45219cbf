"""The vehicle model, defined once: the 6-state dynamic bicycle with linear tyres (thesis 3.4-3.5; docs/model.md).

State x = [Vx, Vy, psi, psidot, X, Y] (body velocities at the centre of gravity, yaw, yaw rate,
CG position in the map frame), input u = [delta, a] (front steering angle, acceleration command).
Parameters are the tuple ``P = (m, Iz, Cf, Cr, lf, lr, mu g)`` (:func:`params_tuple`).

Every user derives from the functions here, so the equations exist in one place:

- :func:`rhs` - the continuous dynamics f(x, u) (:func:`body` with linear tyre forces);
- :func:`lpv` - the thesis's LPV factorisation f = A(Vx, Vy, psi, delta) x + B(delta) u (eq. 4.8),
  its varying entries scaled by a step ``h`` (h = 1: A and B themselves; h = Ts: the Euler
  increments of Ad = I + Ts A, Bd = Ts B, in the form the MPC's kernels add to the identity);
- :func:`heading` - d(X', Y')/d psi, the sensitivity the thesis factorisation leaves out;
- :func:`jacobian` - the analytic Jacobian's varying entries;
- :func:`rk4` - classical RK4 with substeps and zero-order-hold input (the plant's integrator);
- :func:`discretise` - the prediction's discretisation of the frozen model of one step (euler,
  rk4, zoh: MPCSettings.discretisation, docs/prediction.md), every formulation's; its numpy twin
  :func:`discretise_arrays` for the reference path.

The functions are written on plain floats with numpy's ``sin``/``cos`` and no branches, and
compiled with numba (``njit``, ``cache=True``) where numba is present: the plant's RK4 and the
MPC's kernels call the compiled versions, and the same source, called uncompiled on arrays
(:func:`vectorised`), gives the numpy reference path of the MPC and
:mod:`av_foundation.linearisation`. The numpy path therefore checks the kernels' condensing
and QP assembly against the same model, and the tests check the model's derivations against
each other (LPV form and Jacobian against :func:`rhs`).

Constant entries (not returned): A[2, 3] = 1 (psi' = psidot), B[0, 1] = 1 (a enters Vx'); the
Jacobian has the same two constants.
"""
from __future__ import annotations

import numpy as np
from numpy import cos, sin

from av_foundation.compiled import COMPILED, jit as _jit, vectorised  # noqa: F401

from av_foundation.layout import INPUT_NAMES, N_INPUTS, N_STATES, STATE_NAMES  # noqa: F401  (re-exported)

def params_tuple(p) -> tuple:
    """``P = (m, Iz, Cf, Cr, lf, lr, mu g)`` of a :class:`av_foundation.params.VehicleParams`."""
    return (float(p.mass), float(p.inertia_z), float(p.cornering_front), float(p.cornering_rear),
            float(p.lf), float(p.lr), float(p.mu * p.g))


@_jit
def body(vx, vy, psi, r, delta, a, fyf, fyr, P):
    """The rigid-body equations of the bicycle given the lateral tyre forces Fyf, Fyr:
    (Vx', Vy', psi', psidot', X', Y'). Shared by :func:`rhs` (linear tyres) and the plant with
    Pacejka tyres (av_plant_sim.plants), so the two differ only in their tyres."""
    m, iz, cf, cr, lf, lr, mug = P
    sd, cd = sin(delta), cos(delta)
    cp, sp = cos(psi), sin(psi)
    return (a - mug - fyf * sd / m + r * vy,
            (fyr + fyf * cd) / m - r * vx,
            r,
            (lf * fyf * cd - lr * fyr) / iz,
            vx * cp - vy * sp,
            vx * sp + vy * cp)


@_jit
def rhs(vx, vy, psi, r, delta, a, P):
    """f(x, u): (Vx', Vy', psi', psidot', X', Y').

    Front and rear lateral tyre forces Fyf = Cf (delta - (Vy + lf r) / Vx),
    Fyr = -Cr (Vy - lr r) / Vx (linear tyres, small slip angles); rolling resistance mu g."""
    cf, cr, lf, lr = P[2], P[3], P[4], P[5]
    fyf = cf * (delta - (vy + lf * r) / vx)
    fyr = -cr * (vy - lr * r) / vx
    return body(vx, vy, psi, r, delta, a, fyf, fyr, P)


@_jit
def lpv(vx, vy, psi, delta, P, h):
    """h times the varying entries of the LPV matrices A(Vx, Vy, psi, delta), B(delta):

    (A00, A01, A03, A11, A13, A31, A33, A40, A41, A50, A51, B00, B10, B30) * h.

    A x + B u = f(x, u) exactly (the thesis's factorisation: -mu g = A00 Vx, the tyre forces'
    1/Vx terms in the Vx, Vy, psidot columns, Fyf's delta term in B)."""
    m, iz, cf, cr, lf, lr, mug = P
    sd, cd = sin(delta), cos(delta)
    cp, sn = cos(psi), sin(psi)
    ivx = h / vx
    a01 = (cf / m) * sd * ivx
    t = (cr * lr - cf * lf * cd) * ivx
    return (-(mug * ivx),
            a01,
            lf * a01 + h * vy,
            -((cr + cf * cd) * (ivx / m)),
            t / m - h * vx,
            t / iz,
            -((cf * lf * lf * cd + cr * lr * lr) * (ivx / iz)),
            h * cp,
            -(h * sn),
            h * sn,
            h * cp,
            -(h * cf / m) * sd,
            (h * cf / m) * cd,
            (h * cf * lf / iz) * cd)


@_jit
def heading(vx, vy, psi):
    """(dX'/dpsi, dY'/dpsi) = (-Vx sin psi - Vy cos psi, Vx cos psi - Vy sin psi)."""
    cp, sn = cos(psi), sin(psi)
    return -vx * sn - vy * cp, vx * cp - vy * sn


@_jit
def jacobian(vx, vy, psi, r, delta, P):
    """Varying entries of df/dx and df/du at (x, u):

    (J00, J01, J03, J10, J11, J13, J30, J31, J33, J40, J41, J42, J50, J51, J52, Ju00, Ju10, Ju30)."""
    m, iz, cf, cr, lf, lr, mug = P
    sd, cd = sin(delta), cos(delta)
    ivx = 1.0 / vx
    fyf = cf * (delta - (vy + lf * r) * ivx)
    # partial derivatives of the tyre forces
    dfyf_vx = cf * (vy + lf * r) * ivx * ivx
    dfyf_vy = -cf * ivx
    dfyf_r = -cf * lf * ivx
    dfyr_vx = cr * (vy - lr * r) * ivx * ivx
    dfyr_vy = -cr * ivx
    dfyr_r = cr * lr * ivx
    cp, sp = cos(psi), sin(psi)
    dfd = cf * cd - fyf * sd  # d(Fyf cos d)/dd
    return (-sd / m * dfyf_vx,
            -sd / m * dfyf_vy + r,
            -sd / m * dfyf_r + vy,
            (dfyr_vx + cd * dfyf_vx) / m - r,
            (dfyr_vy + cd * dfyf_vy) / m,
            (dfyr_r + cd * dfyf_r) / m - vx,
            (lf * cd * dfyf_vx - lr * dfyr_vx) / iz,
            (lf * cd * dfyf_vy - lr * dfyr_vy) / iz,
            (lf * cd * dfyf_r - lr * dfyr_r) / iz,
            cp,
            -sp,
            -vx * sp - vy * cp,
            sp,
            cp,
            vx * cp - vy * sp,
            -(cf * sd + fyf * cd) / m,
            dfd / m,
            lf * dfd / iz)


@_jit
def rk4_clamped(x0, x1, x2, x3, x4, x5, delta, a, h, vx_min, P):
    """One classical RK4 step of :func:`rhs` with Vx clamped to vx_min inside f: the one RK4 step
    of the model (:func:`rk4` with vx_min = -inf; ``nmpc``'s prediction with the rk4
    discretisation with the model's vx_min)."""
    h2, h6 = 0.5 * h, h / 6.0
    k10, k11, k12, k13, k14, k15 = rhs(max(x0, vx_min), x1, x2, x3, delta, a, P)
    k20, k21, k22, k23, k24, k25 = rhs(max(x0 + h2 * k10, vx_min), x1 + h2 * k11, x2 + h2 * k12,
                                  x3 + h2 * k13, delta, a, P)
    k30, k31, k32, k33, k34, k35 = rhs(max(x0 + h2 * k20, vx_min), x1 + h2 * k21, x2 + h2 * k22,
                                  x3 + h2 * k23, delta, a, P)
    k40, k41, k42, k43, k44, k45 = rhs(max(x0 + h * k30, vx_min), x1 + h * k31, x2 + h * k32,
                                  x3 + h * k33, delta, a, P)
    return (x0 + h6 * (k10 + 2.0 * k20 + 2.0 * k30 + k40), x1 + h6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41),
            x2 + h6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42), x3 + h6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43),
            x4 + h6 * (k14 + 2.0 * k24 + 2.0 * k34 + k44), x5 + h6 * (k15 + 2.0 * k25 + 2.0 * k35 + k45))


@_jit
def rk4(x0, x1, x2, x3, x4, x5, delta, a, dt, substeps, P):
    """``substeps`` classical RK4 steps (:func:`rk4_clamped`, unclamped) of size dt / substeps of
    :func:`rhs` with u held (ZOH): the plant's integrator."""
    h = dt / substeps
    for _ in range(substeps):
        x0, x1, x2, x3, x4, x5 = rk4_clamped(x0, x1, x2, x3, x4, x5, delta, a, h, -np.inf, P)
    return (x0, x1, x2, x3, x4, x5)


# ------------------------------------------------------------------ discretisation
# How the prediction turns the continuous model of one step, frozen at its scheduling (or
# linearisation) point, x' = A x + B u + c with u held over the step, into
# x_{i+1} = Ad x_i + Bd u_i + cd (MPCSettings.discretisation; docs/prediction.md):
#   euler: Ad = I + Ts A, Bd = Ts B, cd = Ts c (the thesis's; written out by each formulation,
#          in the arithmetic it always used);
#   rk4:   one classical RK4 step of the frozen affine system = the 4th-order Taylor series of
#          expm(M Ts), M = [[A, B, c], [0, 0, 0]] (9 x 9);
#   zoh:   expm(M Ts) itself (exact zero-order hold), by scaling and squaring of a degree-12
#          Taylor series (scaled to ||A Ts / 2^s||_1 <= 0.5: truncation below 2e-14).
# Only the top six rows of M's powers are non-zero (the last three rows of M are), and the top
# six rows of expm(M Ts) are [Ad, Bd, cd]: every product below is (6 x 6) times (6 x 9).
DISCRETISATIONS = ("euler", "rk4", "zoh")  # codes 0, 1, 2 (av_foundation.params lists the same)
ZOH_DEGREE = 12
ZOH_THETA = 0.5


@_jit
def _mul_into(X, E, T, W):
    """W (6 x 9) = [0, E] + X T: X 6 x 6, E 6 x 3, T 6 x 9 (W must not be T); zeros of X skipped.
    The one product of the Taylor series (X = A h, E = h [B, c]) and of its squaring (X, E = T's
    own blocks)."""
    for r in range(6):
        for j in range(6):
            W[r, j] = 0.0
        W[r, 6] = E[r, 0]
        W[r, 7] = E[r, 1]
        W[r, 8] = E[r, 2]
        for l in range(6):
            a = X[r, l]
            if a != 0.0:
                for j in range(9):
                    W[r, j] += a * T[l, j]


@_jit
def _taylor(Ah, Eh, q, T, W):
    """T (6 x 9) = top rows of sum_{k=0..q} (M h)^k / k!, M h = [[Ah, Eh], [0, 0]] (Eh: 6 x 3
    = h [B, c]), by Horner: T <- [I, 0] + (M h / k) [T; 0, I] for k = q..1 (W: scratch). The
    structural zeros of Ah are skipped (adding their zero products would not change a bit)."""
    for r in range(6):
        for j in range(9):
            T[r, j] = 1.0 if j == r else 0.0
    for k in range(q, 0, -1):
        ik = 1.0 / k
        _mul_into(Ah, Eh, T, W)
        for r in range(6):
            for j in range(9):
                T[r, j] = W[r, j] * ik + (1.0 if j == r else 0.0)


@_jit
def discretise(A, B, c, ts, method, Ad, Bd, cd):
    """(Ad, Bd, cd) of the frozen continuous model (A 6 x 6, B 6 x 2, c 6) over one step ts:
    method 1 ``rk4``, 2 ``zoh``, 0 ``euler`` (I + ts A, ts B, ts c); see DISCRETISATIONS. The
    outputs may be the inputs themselves (everything is read before anything is written)."""
    discretise_into(A, B, c, ts, method, Ad, Bd, cd, np.empty((4, 6, 9)))


@_jit
def discretise_into(A, B, c, ts, method, Ad, Bd, cd, S):
    """:func:`discretise` with its scratch S (4, 6, 9) given (a caller discretising a whole
    horizon allocates it once)."""
    if method == 0:
        for r in range(6):
            for j in range(6):
                Ad[r, j] = (1.0 if j == r else 0.0) + ts * A[r, j]
            Bd[r, 0] = ts * B[r, 0]
            Bd[r, 1] = ts * B[r, 1]
            cd[r] = ts * c[r]
        return
    s = 0
    h = ts
    if method == 2:
        nrm = 0.0  # ||A ts||_1 (the c column does not enter the powers' growth)
        for j in range(6):
            col = 0.0
            for r in range(6):
                col += abs(A[r, j])
            if col > nrm:
                nrm = col
        nrm *= ts
        while nrm > ZOH_THETA and s < 64:
            nrm *= 0.5
            s += 1
        h = ts / (2.0 ** s)
    Ah, Eh, T, W = S[0], S[1], S[2], S[3]
    for r in range(6):
        for j in range(6):
            Ah[r, j] = h * A[r, j]
        Eh[r, 0] = h * B[r, 0]
        Eh[r, 1] = h * B[r, 1]
        Eh[r, 2] = h * c[r]
    _taylor(Ah, Eh, 4 if method == 1 else ZOH_DEGREE, T, W)
    for _ in range(s):  # E^2 = [[Phi, G], [0, I]]^2: top rows Phi [Phi, G] + [0, G]
        _mul_into(T[:, :6], T[:, 6:], T, W)
        for r in range(6):
            for j in range(9):
                T[r, j] = W[r, j]
    for r in range(6):
        for j in range(6):
            Ad[r, j] = T[r, j]
        Bd[r, 0] = T[r, 6]
        Bd[r, 1] = T[r, 7]
        cd[r] = T[r, 8]


def discretise_arrays(A, B, c, ts, method):
    """The numpy twin of :func:`discretise` on a horizon's arrays (A (N, 6, 6), B (N, 6, 2), c
    (N, 6)): the same series and scaling, as batched matrix products; returns (Ad, Bd, cd)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    c = np.asarray(c, dtype=float)
    N = A.shape[0]
    code = DISCRETISATIONS.index(method) if isinstance(method, str) else int(method)
    if code == 0:
        return np.eye(6) + ts * A, ts * B, ts * c
    s = np.zeros(N, dtype=int)
    if code == 2:
        nrm = np.abs(A).sum(axis=1).max(axis=1) * ts
        while True:
            big = (nrm > ZOH_THETA) & (s < 64)
            if not big.any():
                break
            nrm = np.where(big, nrm * 0.5, nrm)
            s += big
    h = ts / (2.0 ** s)
    Ah = A * h[:, None, None]
    Eh = np.concatenate([B, c[:, :, None]], axis=2) * h[:, None, None]
    I9 = np.zeros((6, 9))
    I9[:, :6] = np.eye(6)
    Z = np.zeros((N, 6, 9))
    T = np.broadcast_to(I9, (N, 6, 9)).copy()
    for k in range(4 if code == 1 else ZOH_DEGREE, 0, -1):
        Z[:, :, 6:] = Eh
        Z[:, :, :6] = 0.0
        T = (Z + Ah @ T) * (1.0 / k) + I9
    for m in range(int(s.max()) if N else 0):
        sq = s > m
        Z[:, :, :6] = 0.0
        Z[:, :, 6:] = T[:, :, 6:]
        T2 = Z + T[:, :, :6] @ T
        T = np.where(sq[:, None, None], T2, T)
    return T[:, :, :6].copy(), T[:, :, 6:8].copy(), T[:, :, 8].copy()


# Vector forms of the same functions, on a state x, an input u and a VehicleParams p

def dynamics(x, u, p) -> tuple:
    """Continuous dynamics f(x, u) (:func:`rhs` on a state and input vector), as plain floats."""
    return rhs(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(u[0]), float(u[1]),
                     params_tuple(p))


def rk4_step(x, u, dt: float, p, substeps: int = 1) -> tuple:
    """Integrate ``substeps`` classical RK4 steps of size dt/substeps with u held (ZOH).

    :func:`rk4`, compiled where numba is present (the closed loop calls
    it 2,800 times per U-shape run)."""
    return rk4(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5]),
                     float(u[0]), float(u[1]), float(dt), int(substeps), params_tuple(p))
