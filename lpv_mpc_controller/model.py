"""The vehicle model, defined once: the 6-state dynamic bicycle with linear tyres (SPEC.md, thesis 3.4-3.5).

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
- :func:`rk4` - classical RK4 with substeps and zero-order-hold input (the plant's integrator).

The functions are written on plain floats with numpy's ``sin``/``cos`` and no branches, and
compiled with numba (``njit``, ``cache=True``) where numba is present: the plant's RK4 and the
MPC's kernels call the compiled versions, and the same source, called uncompiled on arrays
(:func:`vectorised`), gives the numpy reference path of the MPC and
:mod:`lpv_mpc_controller.prediction`. The numpy path therefore checks the kernels' condensing
and QP assembly against the same model, and the tests check the model's derivations against
each other (LPV form and Jacobian against :func:`rhs`).

Constant entries (not returned): A[2, 3] = 1 (psi' = psidot), B[0, 1] = 1 (a enters Vx'); the
Jacobian has the same two constants.
"""
from __future__ import annotations

import os
import types

from numpy import cos, sin

try:  # pragma: no cover - which branch runs depends on the machine
    if os.environ.get("LPV_MPC_KERNELS", "numba") == "numpy":
        raise ImportError("numpy path selected by LPV_MPC_KERNELS=numpy")
    import numba
    COMPILED = True
except ImportError:
    numba = None
    COMPILED = False


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if COMPILED else fn


def vectorised(fn):
    """The uncompiled source of a model function: the same expressions, callable on numpy arrays
    (model functions it calls are taken uncompiled too)."""
    py = getattr(fn, "py_func", None)
    if py is None:
        return fn
    g = dict(py.__globals__)
    for k, v in py.__globals__.items():
        if getattr(v, "py_func", None) is not None:
            g[k] = v.py_func
    return types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, py.__closure__)


def params_tuple(p) -> tuple:
    """``P = (m, Iz, Cf, Cr, lf, lr, mu g)`` of a :class:`lpv_mpc_av.params.VehicleParams`."""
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
def rk4(x0, x1, x2, x3, x4, x5, delta, a, dt, substeps, P):
    """``substeps`` classical RK4 steps of size dt / substeps of :func:`rhs` with u held (ZOH)."""
    h = dt / substeps
    h2, h6 = 0.5 * h, h / 6.0
    for _ in range(substeps):
        k10, k11, k12, k13, k14, k15 = rhs(x0, x1, x2, x3, delta, a, P)
        k20, k21, k22, k23, k24, k25 = rhs(x0 + h2 * k10, x1 + h2 * k11, x2 + h2 * k12, x3 + h2 * k13, delta, a, P)
        k30, k31, k32, k33, k34, k35 = rhs(x0 + h2 * k20, x1 + h2 * k21, x2 + h2 * k22, x3 + h2 * k23, delta, a, P)
        k40, k41, k42, k43, k44, k45 = rhs(x0 + h * k30, x1 + h * k31, x2 + h * k32, x3 + h * k33, delta, a, P)
        x0 += h6 * (k10 + 2.0 * k20 + 2.0 * k30 + k40)
        x1 += h6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
        x2 += h6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
        x3 += h6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)
        x4 += h6 * (k14 + 2.0 * k24 + 2.0 * k34 + k44)
        x5 += h6 * (k15 + 2.0 * k25 + 2.0 * k35 + k45)
    return (x0, x1, x2, x3, x4, x5)
