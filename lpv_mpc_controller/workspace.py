"""The MPC's persistent arrays: one float and one int buffer with named views (:class:`Workspace`).

The compiled kernels (:mod:`lpv_mpc_controller.kernels`, :mod:`lpv_mpc_controller.model_kernels`)
take the two buffers and find every part through the offsets in the int buffer's header, so a
kernel call unboxes a handful of arguments instead of thirty (numba's per-argument cost is about
50 ns) and allocates nothing; the MPC and its numpy reference path hold numpy views of the same
parts. Parts are addressed by name: ``F_*`` (float parts), ``I_*`` (int parts), ``D_*`` (the
header's dimensions), ``SV_*`` (the servo part) and, for the limits vector and the rows, the
indices of :mod:`lpv_mpc_controller.qp_layout`.
"""
from __future__ import annotations

import numpy as np

from av_foundation.compiled import jit
from lpv_mpc_controller.qp_layout import FAMILIES, LIMITS, N_SOFT

# Float parts, in order. Sizes in terms of N (prediction), Nc (control), nz (QP variables), m (QP
# rows), nP / nA (stored values of P / A).
FLOAT_PARTS = ("A", "B", "cvec", "sched_x", "sched_u", "xf", "Gs", "P", "Mt",
               "q", "l", "u", "z0", "Px", "Ax", "vp", "lim", "dscale", "r2", "q2", "servo", "dist", "su_ap", "Ad")
INT_PARTS = ("dims", "ncols", "hold", "P_idx", "A_idx", "apos", "rows")
# the parts' indices, for the kernels: ws[o[F_A]:o[F_A + 1]] is A, flat
(F_A, F_B, F_CVEC, F_SX, F_SU, F_XF, F_GS, F_P, F_MT, F_Q, F_L, F_U, F_Z0, F_PX, F_AX, F_VP, F_LIM,
 F_DSCALE, F_R2, F_Q2, F_SERVO, F_DIST, F_SUAP, F_AD) = range(len(FLOAT_PARTS))
I_DIMS, I_NCOLS, I_HOLD, I_PIDX, I_AIDX, I_APOS, I_ROWS = range(len(INT_PARTS))
# the header's dimensions (and "dense": 1 when a dense solver reads P and Ad), then the parts' offsets
DIMS = ("N", "Nc", "nz", "m", "nP", "nA", "dense")
D_N, D_NC, D_NZ, D_M, D_NP, D_NA, D_DENSE = range(len(DIMS))
F0 = len(DIMS)                     # the float parts' offsets,
I0 = F0 + len(FLOAT_PARTS) + 1     # the int parts' offsets,
N_HEAD = I0 + len(INT_PARTS) + 1   # all in the int workspace's header ("dims")
# the servo part: s0, alpha, beta, on, then beta alpha^i for i = 0..N-1
SV_S0, SV_ALPHA, SV_BETA, SV_ON, SV_POW = range(5)
N_VP = 7  # vp: model.params_tuple


def float_shapes(N, Nc, nz, m, nP, nA):
    """Shapes of FLOAT_PARTS."""
    nd = 2 * Nc
    return ((N, 6, 6), (N, 6, 2), (N, 6), (N, 6), (N, 2), (N + 1, 6), (N, 6, nd), (nz, nz), (nz, m),
            (nz,), (m,), (m,), (nz,), (nP,), (nA,), (N_VP,), (len(LIMITS),), (nd,), (nd,), (N, 6),
            (SV_POW + N,), (6,), (N, 2), (m - nd, nz))


def int_shapes(N, Nc, nP, nA):
    """Shapes of INT_PARTS."""
    return ((N_HEAD,), (N,), (N,), (nP,), (nA,), (N_SOFT, N, 2 * Nc), (len(FAMILIES) + 1,))


def _offsets(shapes):
    return np.concatenate([[0], np.cumsum([int(np.prod(s)) for s in shapes])]).astype(np.int64)


class Workspace:
    """One float and one int buffer holding every persistent array of an MPC, with named views.

    ``ws.A`` is a (N, 6, 6) numpy view into ``ws.f``; writing into a view writes the buffer the
    kernels read. From the :class:`~lpv_mpc_controller.qp_layout.QPLayout`: ``rows`` (the first row
    of each family, then m), ``apos[k, i, a]`` (the position in ``Ax`` of soft family k, step i,
    decision a), ``P_idx`` / ``A_idx`` (the stored entries), ``ncols`` and ``hold``. ``vp`` = (m,
    Iz, Cf, Cr, lf, lr, mu g); ``lim``: the values of qp_layout.LIMITS; ``dims``: DIMS, then the
    offsets.

    Steering servo (first-order lag tau, ``servo_tau``): ``servo`` = (s0, alpha, beta, on,
    beta alpha^0 .. beta alpha^(N-1)) with s0 the servo's angle at the plan's start, alpha =
    exp(-Ts / tau), beta = tau (1 - alpha) / Ts; ``on`` = 1 when tau > 0. The steering the
    prediction applies in step i is the servo angle's exact mean over the step,
    dbar_i = beta s_i + (1 - beta) c_i with s_{i+1} = alpha s_i + (1 - alpha) c_i (c: commands);
    so the applied steering is u_prev + beta alpha^i (s0 - u_prev) (free) plus, per increment l <= i,
    (1 - beta alpha^(i - l)) du_l. ``dist``: the disturbance's increment per step (Ts times the
    estimated Vx', Vy', yaw rate' disturbance), added to every step's affine term. ``su_ap``:
    the scheduling inputs with the servo (the previous plan's commands, filtered from s0).

    Dense solver (``dims[D_DENSE]`` = 1, :mod:`lpv_mpc_controller.qp_daqp`): the kernels also write
    the whole symmetric Hessian into ``P`` and the constraint rows after the box (the steering and
    soft rows, m - nd of them, row-major) into ``Ad``; the box is the solver's simple bounds.
    """

    def __init__(self, layout):
        L = layout
        N, Nc, nz, m, nP, nA = L.N, L.Nc, L.nz, L.m, L.nP, L.nA
        self.f, off = self._buffer(FLOAT_PARTS, float_shapes(N, Nc, nz, m, nP, nA), np.float64)
        self.i, ioff = self._buffer(INT_PARTS, int_shapes(N, Nc, nP, nA), np.int64)
        self.dims[:F0] = (N, Nc, nz, m, nP, nA, 0)
        self.dims[F0:I0] = off
        self.dims[I0:N_HEAD] = ioff
        self.P_idx[:], self.A_idx[:] = L.P_idx, L.A_idx
        self.ncols[:], self.hold[:] = L.ncols, L.hold
        self.apos[:], self.rows[:] = L.apos, L.row_starts

    def _buffer(self, names, shapes, dtype):
        off = _offsets(shapes)
        buf = np.zeros(int(off[-1]), dtype=dtype)
        for k, (name, shape) in enumerate(zip(names, shapes)):
            setattr(self, name, buf[off[k]:off[k + 1]].reshape(shape))
        return buf, off


@jit
def dims(wi):
    """(N, Nc, nz, m) from the int workspace's header."""
    return wi[D_N], wi[D_NC], wi[D_NZ], wi[D_M]


@jit
def foff(wi):
    """The float parts' offsets: ws[o[F_X]:o[F_X + 1]] is part X."""
    return wi[F0:I0]


@jit
def ioff(wi):
    """The int parts' offsets."""
    return wi[I0:N_HEAD]


@jit
def params(ws, o):
    """The vehicle parameters (model.params_tuple) from the float workspace."""
    vp = ws[o[F_VP]:o[F_VP + 1]]
    return (vp[0], vp[1], vp[2], vp[3], vp[4], vp[5], vp[6])
