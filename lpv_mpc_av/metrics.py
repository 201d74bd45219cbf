"""Tracking metrics of a closed-loop run (offline or from a bag), including the thesis's PSO fitness.

Cross-track error is the distance to the reference *path* (the polyline of the geometric path),
not to the time-indexed reference point; position error is the time-indexed one.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from av_foundation.model import dynamics


def wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def cross_track(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 2) to the polyline ``path`` (M, 2)."""
    tree = cKDTree(path)
    _, j = tree.query(points)
    best = np.full(points.shape[0], np.inf)
    for off in (-1, 0):
        a_idx = np.clip(j + off, 0, path.shape[0] - 2)
        a = path[a_idx]
        b = path[a_idx + 1]
        ab = b - a
        L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
        s = np.clip(np.einsum("ij,ij->i", points - a, ab) / L2, 0.0, 1.0)
        d = np.hypot(*(points - (a + s[:, None] * ab)).T)
        best = np.minimum(best, d)
    return best


def reference_states(reference, t: np.ndarray) -> np.ndarray:
    """Time-indexed reference states (N, 6): [v, 0, psi, psidot, X, Y]."""
    s = reference.sample(t)
    return np.column_stack([s.v, np.zeros_like(s.v), s.psi, s.psidot, s.x, s.y])


def state_errors(states: np.ndarray, ref: np.ndarray) -> np.ndarray:
    e = states - ref
    e[:, 2] = wrap(e[:, 2])
    return e


def fitness(t: np.ndarray, states: np.ndarray, ref: np.ndarray) -> float:
    """Thesis PSO fitness: sum over the six states of the trapezoidal time integral of |error|."""
    e = np.abs(state_errors(states, ref))
    return float(np.sum(np.trapezoid(e, t, axis=0)))


def reference_path(reference, t_end: float) -> np.ndarray:
    """The reference's geometric path (M, 2), sampled every 0.01 s up to max(its end, t_end)."""
    t_path_end = max(reference.t_end, float(t_end))
    n = max(2, int(t_path_end / 0.01) + 1)
    s = reference.sample(np.linspace(0.0, t_path_end, n))
    return np.column_stack([s.x, s.y])


def steering_rate(t, inputs) -> tuple[float, float]:
    """(RMS, integral of the square dt) of the commanded steering rate between consecutive
    periods; inputs (N, 2) applied from t[:N]."""
    n = np.asarray(inputs).shape[0]
    if n < 2:
        return 0.0, 0.0
    dt = np.diff(np.asarray(t, dtype=float)[:n])
    rate = np.diff(np.asarray(inputs, dtype=float)[:, 0]) / dt
    return float(np.sqrt(np.mean(rate ** 2))), float(np.sum(rate ** 2 * dt))


def evaluate(t, states, inputs, reference, constraints, vehicle, *, step_s=None, qp_failures=0,
             path=None) -> dict:
    """Metrics of a run: t (N+1,), states (N+1, 6), inputs (N, 2) applied on [t_k, t_k+1)."""
    t = np.asarray(t, dtype=float)
    states = np.asarray(states, dtype=float)
    inputs = np.asarray(inputs, dtype=float)
    ref = reference_states(reference, t)
    e = state_errors(states, ref)
    if path is None:
        path = reference_path(reference, t[-1])
    ct = cross_track(states[:, 4:6], path)
    pos = np.hypot(e[:, 4], e[:, 5])
    c = constraints
    viol = {}
    if inputs.shape[0]:
        delta, acc = inputs[:, 0], inputs[:, 1]
        viol["delta"] = float(max(0.0, np.max(np.abs(delta)) - c.delta_max))
        viol["ddelta"] = float(max(0.0, np.max(np.abs(np.diff(delta, prepend=delta[0]))) - c.ddelta_max))
        viol["daccel"] = float(max(0.0, np.max(np.abs(np.diff(acc, prepend=acc[0]))) - c.daccel_max))
        vxdot = np.array([dynamics(states[k], inputs[k], vehicle)[0] for k in range(inputs.shape[0])])
        viol["accel"] = float(max(0.0, np.max(vxdot) - c.accel_max, np.max(c.accel_min - vxdot)))
    vx, vy = states[:, 0], states[:, 1]
    viol["vx"] = float(max(0.0, np.max(c.vx_min - vx), np.max(vx - c.vx_max)))
    viol["vy"] = float(max(0.0, np.max(np.abs(vy) - c.vy_ratio * vx)))
    rate_rms, rate_sq = steering_rate(t, inputs)
    out = {
        "duration_s": float(t[-1] - t[0]),
        "steps": int(inputs.shape[0]),
        "cross_track_rms_m": float(np.sqrt(np.mean(ct ** 2))),
        "cross_track_max_m": float(np.max(ct)),
        "cross_track_integral_m_s": float(np.trapezoid(ct, t)),
        "position_rms_m": float(np.sqrt(np.mean(pos ** 2))),
        "position_max_m": float(np.max(pos)),
        "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(e[:, 2] ** 2)))),
        "heading_max_deg": float(np.degrees(np.max(np.abs(e[:, 2])))),
        "speed_rms_mps": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        "steering_rate_rms_rad_s": rate_rms,
        "steering_rate_sq_integral": rate_sq,  # integral of (d delta / dt)^2 dt [rad^2 / s]
        "max_violation": viol,
        "qp_failures": int(qp_failures),
        "fitness": fitness(t, states, ref),
    }
    if step_s is not None and len(step_s):
        ms = np.asarray(step_s) * 1e3
        out["step_ms_median"] = float(np.median(ms))
        out["step_ms_p99"] = float(np.percentile(ms, 99))
    return out
