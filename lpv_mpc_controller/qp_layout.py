"""The condensed MPC's QP, written once: its decisions, its row families and where each one lives.

Decisions z = (w, s): the scaled input increments w = du / du_max over the control horizon
(nd = 2 Nc, steering and acceleration per step; |w| <= 1 conditions the QP well), then one slack
per entry of :data:`SLACKS`. Rows of the constraint matrix (m x nz), in the order of
:data:`FAMILIES`:

| family | rows | kind | constraint |
|---|---|---|---|
| ``du_box`` | nd | hard | -1 <= w <= 1 (the increment limits) |
| ``delta`` | Nc | hard | abs(u_prev + sum_{l <= j} du_l) <= delta_max, on the steering |
| each of :data:`SOFT` | Np each | soft | row + s >= lo (lower-bounded) or row - s <= hi (upper) |

One slack per group (Vx, Vy, net acceleration) relaxes both sides of its families with a quadratic
penalty, so the QP is always feasible; its sign in a family's rows follows the family's side (+ on
a lower-bounded row, - on an upper-bounded one), and a negative slack only tightens, so the optimum
never takes one. Row i of a soft family depends only on the increments du_0..du_min(i, Nc-1)
(lower block-triangular), and only those entries are stored; the Hessian is the dense upper
triangle of the w block and the slacks' diagonal.

:class:`QPLayout` derives from these tables the sizes and offsets, the sparsity patterns of the
constraint matrix and the Hessian with their constant entries (box, steering coefficients, slack
signs), OSQP's CSC matrices, the positions in the constraint values of the entries each step
rewrites (``apos``) and the first row of each family (``row_starts``: the kernels read it from the
workspace's ``rows``, at ``ROW_BOX``, ``ROW_DELTA``, ``ROW_SOFT + k``). A soft family's row and
bound are :func:`soft_coefficients` and :func:`soft_bounds`: one definition, compiled for the
kernels and taken uncompiled on arrays by the numpy path (``vectorised``).

:data:`LIMITS` names the entries of the limits vector (the workspace's ``lim``) the kernels read,
at the indices ``LIM_*``. A new soft constraint on Vx, Vy or Vx' is one more :data:`SOFT` entry
and one more value in each of :func:`soft_coefficients` and :func:`soft_bounds` (on another state,
both functions also take its sensitivity and free response; a new slack group is one more
:data:`SLACKS` entry); sizes, offsets, patterns and both paths' loops follow from the tables.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from av_foundation.compiled import jit

INF = 1e30  # no bound (OSQP_INFTY: OSQP takes a bound of magnitude 1e30 or more as none)

# the limits vector (Workspace.lim): the constraints' values, Ts and the discretisation's code
LIMITS = ("vx_min", "vx_max", "vy_ratio", "accel_min", "accel_max", "delta_max", "ts", "disc")
(LIM_VX_MIN, LIM_VX_MAX, LIM_VY_RATIO, LIM_ACCEL_MIN, LIM_ACCEL_MAX, LIM_DELTA_MAX, LIM_TS,
 LIM_DISC) = range(len(LIMITS))


def limits_vector(constraints, ts: float, disc: int) -> tuple:
    """The values of :data:`LIMITS` (disc: the discretisation's index in model.DISCRETISATIONS)."""
    extra = {"ts": ts, "disc": disc}
    return tuple(float(extra[n] if n in extra else getattr(constraints, n)) for n in LIMITS)


@dataclass(frozen=True)
class SoftFamily:
    """Np soft rows, one per predicted step: relaxed by slack ``slack`` (an index into SLACKS),
    bounded below (``lower``: row + s >= lo) or above (row - s <= hi)."""
    name: str
    slack: int
    lower: bool

    @property
    def sign(self) -> float:
        """The slack's coefficient in the family's rows."""
        return 1.0 if self.lower else -1.0


SLACKS = ("vx", "vy", "accel")  # the soft constraints' slacks (MPCResult.slack, in this order)
SOFT = (SoftFamily("vx_lo", 0, True), SoftFamily("vx_hi", 0, False),
        SoftFamily("vy_hi", 1, False), SoftFamily("vy_lo", 1, True),
        SoftFamily("accel_lo", 2, True), SoftFamily("accel_hi", 2, False))
N_SOFT = len(SOFT)
SOFT_LOWER = tuple(f.lower for f in SOFT)  # each family's side (a constant of the compiled kernels)
FAMILIES = ("du_box", "delta") + tuple(f.name for f in SOFT)  # the rows' order
ROW_BOX, ROW_DELTA, ROW_SOFT = 0, 1, 2  # row_starts[ROW_SOFT + k]: soft family k; row_starts[-1] = m


@jit
def soft_coefficients(gvx, gvy, gacc, ratio):
    """The rows of the soft families (SOFT's order) on one decision, from the sensitivities of the
    predicted Vx, Vy and Vx' to it: Vx, Vx, Vy - ratio Vx, Vy + ratio Vx, Vx', Vx'."""
    return gvx, gvx, gvy - ratio * gvx, gvy + ratio * gvx, gacc, gacc


@jit
def soft_bounds(vx, vy, acc, lim):
    """The soft families' bounds (SOFT's order, each on its family's side) given the free
    response's Vx, Vy and Vx': the limit less the row at the free response (limits vector lim):
    Vx >= vx_min, Vx <= vx_max, Vy - ratio Vx <= 0, Vy + ratio Vx >= 0, accel_min <= Vx' <= accel_max."""
    ratio = lim[LIM_VY_RATIO]
    return (lim[LIM_VX_MIN] - vx, lim[LIM_VX_MAX] - vx, ratio * vx - vy, -(vy + ratio * vx),
            lim[LIM_ACCEL_MIN] - acc, lim[LIM_ACCEL_MAX] - acc)


class QPLayout:
    """Sizes, offsets and sparsity of the QP for Np = ``N`` prediction and Nc control steps."""

    def __init__(self, N: int, Nc: int):
        self.N, self.Nc = N, Nc
        self.nd = nd = 2 * Nc
        self.n_slack = len(SLACKS)
        self.nz = nz = nd + self.n_slack
        sizes = (nd, Nc) + (N,) * N_SOFT
        self.row_starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.m = m = int(self.row_starts[-1])
        # du_l moves u_i for l <= min(i, Nc - 1): u_i holds u_{hold[i]}
        self.k_active = np.minimum(np.arange(N), Nc - 1) + 1
        self.hold = self.k_active - 1
        self.ncols = 2 * self.k_active  # the decisions step i's prediction depends on
        self.n_pw = nd * (nd + 1) // 2  # stored Hessian values of the w block; the slack diagonal follows
        # one plan (kernels.finish): du | u_plan | x_pred | |slack|
        o = np.cumsum([0, nd, 2 * N, 6 * (N + 1), self.n_slack])
        self.out_du, self.out_u, self.out_x, self.out_slack = (slice(int(a), int(b)) for a, b in zip(o, o[1:]))
        self.n_out = int(o[-1])
        # the transposed constraint matrix's pattern (row j: the column of decision j)
        mask = np.zeros((nz, m), dtype=bool)
        box, delta = self.rows(ROW_BOX), self.rows(ROW_DELTA)
        mask[np.arange(nd), box.start + np.arange(nd)] = True
        for j in range(Nc):
            mask[2 * np.arange(j + 1), delta.start + j] = True
        for k, fam in enumerate(SOFT):
            r = self.soft_rows(k)
            for i in range(N):
                mask[:self.ncols[i], r.start + i] = True
            mask[nd + fam.slack, r] = True
        pm = np.zeros((nz, nz), dtype=bool)  # Hessian: dense w block, diagonal slack block
        pm[:nd, :nd] = np.tril(np.ones((nd, nd), dtype=bool))
        pm[np.arange(nd, nz), np.arange(nd, nz)] = True
        self._mask, self._pmask = mask, pm
        self.A_idx = np.flatnonzero(mask.ravel())  # stored entries, in CSC order, as indices of Mt.ravel()
        self.P_idx = np.flatnonzero(pm.ravel())    # P symmetric: rows of tril(P) = columns of triu(P)
        self.nA, self.nP = len(self.A_idx), len(self.P_idx)
        # positions in the constraint values of the soft rows' decision entries (rewritten each step)
        self.apos = np.full((N_SOFT, N, nd), -1, dtype=np.int64)
        for k in range(N_SOFT):
            r0 = self.soft_rows(k).start
            for i in range(N):
                cols = np.arange(self.ncols[i])
                self.apos[k, i, cols] = np.searchsorted(self.A_idx, cols * m + r0 + i)

    def rows(self, family: int) -> slice:
        """The rows of family ``family`` (an index into FAMILIES)."""
        return slice(int(self.row_starts[family]), int(self.row_starts[family + 1]))

    def soft_rows(self, k: int) -> slice:
        """The rows of soft family k (an index into SOFT)."""
        return self.rows(ROW_SOFT + k)

    @property
    def slack_cols(self) -> slice:
        """The slacks' columns."""
        return slice(self.nd, self.nz)

    def constant_entries(self, Mt, ddelta_max: float) -> None:
        """Write the constraint matrix's constant entries into its transpose Mt (nz, m): the box's
        ones, the steering rows' ddelta_max (the angle from the scaled steering increments) and the
        slacks' signs."""
        nd = self.nd
        box, delta = self.rows(ROW_BOX), self.rows(ROW_DELTA)
        Mt[np.arange(nd), box.start + np.arange(nd)] = 1.0
        for j in range(self.Nc):
            Mt[2 * np.arange(j + 1), delta.start + j] = ddelta_max
        for k, fam in enumerate(SOFT):
            Mt[nd + fam.slack, self.soft_rows(k)] = fam.sign

    def initial_bounds(self, lo, up) -> None:
        """Bounds before the first step: the box's -1 <= w <= 1, none elsewhere (each step writes
        the steering rows and the soft rows' bounded side)."""
        lo[:], up[:] = -INF, INF
        box = self.rows(ROW_BOX)
        lo[box], up[box] = -1.0, 1.0

    def constraint_matrix(self, Mt) -> sp.csc_matrix:
        """The constraint matrix (m, nz) in CSC with its stored pattern, values from Mt (its transpose)."""
        return self._csc(self._mask, Mt, self.A_idx, (self.m, self.nz))

    def hessian(self, P) -> sp.csc_matrix:
        """The Hessian's upper triangle in CSC, values from the dense symmetric P."""
        return self._csc(self._pmask, P, self.P_idx, (self.nz, self.nz))

    def _csc(self, mask, dense, idx, shape):
        indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=1))])
        indices = np.concatenate([np.flatnonzero(mask[col]) for col in range(self.nz)])
        return sp.csc_matrix((dense.ravel()[idx], indices, indptr), shape=shape)
