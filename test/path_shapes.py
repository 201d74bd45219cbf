"""Test paths (no tests here): a figure-eight (lemniscate of Bernoulli) sampled by arc length."""
from __future__ import annotations

import numpy as np


def lemniscate(a: float = 60.0, spacing: float = 1.0, noise: float = 0.0, seed: int = 0, laps: float = 1.0):
    """(x, y, dense) of a figure-eight with half-width ``a`` [m], starting at its crossing heading
    -45 deg: points every ``spacing`` metres of arc length (plus Gaussian ``noise`` [m]); ``dense``
    is the exact curve (M, 2) for cross-track errors. The crossing is passed twice per lap, the
    branches at 90 degrees to each other."""
    th = np.linspace(0.0, 2.0 * np.pi * laps, int(200_000 * laps) + 1) + np.pi / 2
    d = 1.0 + np.sin(th) ** 2
    x = -a * np.cos(th) / d
    y = a * np.sin(th) * np.cos(th) / d
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    sq = np.arange(0.0, s[-1] - 1e-9, spacing)
    sq = np.append(sq, s[-1]) if s[-1] - sq[-1] > 0.5 * spacing else sq
    xs, ys = np.interp(sq, s, x), np.interp(sq, s, y)
    if noise:
        rng = np.random.default_rng(seed)
        xs = xs + noise * rng.standard_normal(xs.shape)
        ys = ys + noise * rng.standard_normal(ys.shape)
    return xs, ys, np.column_stack([x, y])
