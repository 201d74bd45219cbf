"""The controller's prediction models, separate from the plant, vectorised along the horizon.

All functions take arrays of N operating points and return stacked matrices (N, 6, 6) and
(N, 6, 2), so a whole horizon is evaluated with a handful of numpy operations.

- :func:`lpv_matrices`: the thesis LPV factorisation x' = A(Vx, Vy, psi, delta) x + B(delta) u
  (thesis eq. 4.8); it reproduces the nonlinear right-hand side exactly.
- :func:`jacobians`: the analytic Jacobian of the nonlinear right-hand side.
- :func:`f_batch`: the nonlinear right-hand side itself, vectorised.

All three are :mod:`av_foundation.model`'s functions (the model's one definition), called
uncompiled on arrays and placed into the matrices.
"""
from __future__ import annotations

import numpy as np

from av_foundation.params import VehicleParams
from av_foundation import model


_rhs = model.vectorised(model.rhs)
_lpv = model.vectorised(model.lpv)
_heading = model.vectorised(model.heading)
_jacobian = model.vectorised(model.jacobian)

# (row, col) of the varying entries model.lpv and model.jacobian return, in their order
LPV_A = ((0, 0), (0, 1), (0, 3), (1, 1), (1, 3), (3, 1), (3, 3), (4, 0), (4, 1), (5, 0), (5, 1))
LPV_B = ((0, 0), (1, 0), (3, 0))
JAC_A = ((0, 0), (0, 1), (0, 3), (1, 0), (1, 1), (1, 3), (3, 0), (3, 1), (3, 3),
         (4, 0), (4, 1), (4, 2), (5, 0), (5, 1), (5, 2))
JAC_B = LPV_B


def _zeroed(a: np.ndarray) -> np.ndarray:
    a.fill(0.0)
    return a


def f_batch(x: np.ndarray, u: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Nonlinear dynamics for states x (N, 6) and inputs u (N, 2); returns (N, 6)."""
    out = np.empty_like(x, dtype=float)
    f = _rhs(x[:, 0], x[:, 1], x[:, 2], x[:, 3], u[:, 0], u[:, 1], model.params_tuple(p))
    for j in range(6):
        out[:, j] = f[j]
    return out


def _fill(A, B, vals, a_idx, b_idx):
    for (r, c), v in zip(a_idx, vals[:len(a_idx)]):
        A[:, r, c] = v
    for (r, c), v in zip(b_idx, vals[len(a_idx):]):
        B[:, r, c] = v


def lpv_matrices(vx, vy, psi, delta, p: VehicleParams, A=None, B=None):
    """Thesis LPV matrices A(Vx, Vy, psi, delta) (N, 6, 6) and B(delta) (N, 6, 2).

    ``A`` and ``B`` may be preallocated outputs (overwritten entirely).
    """
    vx = np.asarray(vx, dtype=float)
    n = vx.shape[0]
    A = np.zeros((n, 6, 6)) if A is None else _zeroed(A)
    B = np.zeros((n, 6, 2)) if B is None else _zeroed(B)
    _fill(A, B, _lpv(vx, np.asarray(vy, dtype=float), np.asarray(psi, dtype=float),
                     np.asarray(delta, dtype=float), model.params_tuple(p), 1.0), LPV_A, LPV_B)
    A[:, 2, 3] = 1.0
    B[:, 0, 1] = 1.0
    return A, B


def heading_columns(vx, vy, psi):
    """d(X', Y')/d psi at the scheduled point: the sensitivity the thesis factorisation drops."""
    return _heading(np.asarray(vx, dtype=float), np.asarray(vy, dtype=float), np.asarray(psi, dtype=float))


def jacobians(x: np.ndarray, u: np.ndarray, p: VehicleParams, A=None, B=None):
    """Analytic Jacobians df/dx (N, 6, 6) and df/du (N, 6, 2) at states x (N, 6), inputs u (N, 2)."""
    n = x.shape[0]
    A = np.zeros((n, 6, 6)) if A is None else _zeroed(A)
    B = np.zeros((n, 6, 2)) if B is None else _zeroed(B)
    _fill(A, B, _jacobian(x[:, 0], x[:, 1], x[:, 2], x[:, 3], u[:, 0], model.params_tuple(p)), JAC_A, JAC_B)
    A[:, 2, 3] = 1.0
    B[:, 0, 1] = 1.0
    return A, B
