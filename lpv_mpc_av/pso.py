"""Particle swarm optimisation after MathWorks' documented ``particleswarm`` algorithm.

A numpy re-implementation of the algorithm described in the Global Optimization Toolbox
page "Particle Swarm Optimization Algorithm" (Kennedy & Eberhart with the adaptive
neighbourhood and inertia of Mezura-Montes & Coello Coello and Pedersen):

* initial positions uniform in ``[lb, ub]``, initial velocities uniform in ``[-r, r]``,
  ``r = ub - lb``; the initial swarm is evaluated as *generation 0*;
* per iteration, every particle ``i`` draws a random subset of ``N`` *other* particles; its
  social best ``g`` is the best personal best among them;
  ``v = W v + y1 u1 (p - x) + y2 u2 (g - x)``, ``x = x + v``; components pushed outside the
  bounds are clamped onto them and that velocity component is set to 0;
* after evaluating, personal bests are updated. If the swarm best improved: ``c = max(0, c-1)``
  and ``N = minN``; otherwise ``c = c + 1`` and ``N = min(N + minN, SwarmSize - 1)`` (only
  ``SwarmSize - 1`` other particles exist). Then, *every* iteration, ``W = 2W`` if ``c < 2``,
  ``W = W/2`` if ``c > 5``, clipped to the inertia range. The documentation lists the ``W``
  rule under the "improved" branch; MATLAB itself (and Iadevaia et al. 2010, which it cites)
  applies it every iteration. Taken literally the listing never lowers ``W`` from its start
  value 1.1 while the swarm stalls, so the swarm does not contract (an 8-D sphere stalls at
  ``f ~ 10``); this module follows MATLAB's behaviour;
* ``initial_swarm`` (MATLAB's ``InitialSwarmMatrix``): k <= SwarmSize given points replace the
  first k initial positions (after the random draws, so the random stream is the same);
* ``minN = max(2, floor(SwarmSize * MinNeighborsFraction))`` (at most ``SwarmSize - 1``),
  ``W`` starts at ``max(InertiaRange)``, ``c`` at 0;
* stops after ``max_iterations`` iterations beyond generation 0 (``'max_iterations'``), when
  the best value ``b`` is ``<= objective_limit`` (``'objective_limit'``), or, at iteration
  ``k > S = max_stall_iterations``, when ``|b[k-S+1] - b[k]| / max(1, |b[k]|) <=
  function_tolerance`` (``'stall'``; MATLAB's "relative change over the stall window", which is
  an absolute change for ``|b| < 1``).

Determinism: every random number comes from one ``numpy.random.Generator(PCG64(seed))`` and
is drawn inside :meth:`ParticleSwarm.ask` in a fixed order and amount (neighbour keys
``(n, n-1)``, then ``u1`` and ``u2``, each ``(n, d)``), independent of how or where the
objective is evaluated. The same seed therefore gives bit-identical results for any evaluator.

Non-finite objective values (NaN, +inf, -inf) are replaced by ``+inf``: such a point is never
a personal or swarm best unless nothing finite has been seen yet.

The optimiser is an ask/tell state machine whose whole state is JSON-serialisable
(:meth:`ParticleSwarm.state_dict`), so a run can be checkpointed and resumed bit for bit.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Optional, Sequence

import numpy as np

__all__ = ["ParticleSwarm", "PSOResult", "minimize", "STATE_VERSION"]

STATE_VERSION = 1

_DEFAULTS = dict(
    swarm_size=50,
    max_iterations=30,
    seed=0,
    self_adjustment_weight=1.49,
    social_adjustment_weight=1.49,
    inertia_range=(0.1, 1.1),
    min_neighbors_fraction=0.25,
    max_stall_iterations=20,
    function_tolerance=1e-6,
    objective_limit=None,
    initial_swarm=None,
)


def _jf(value: float):
    """A float for JSON: finite values as floats (exact round trip), others as strings."""
    value = float(value)
    return value if math.isfinite(value) else repr(value)  # 'inf', '-inf', 'nan'


def _jarr(a: np.ndarray) -> list:
    a = np.asarray(a, dtype=float)
    if np.all(np.isfinite(a)):
        return a.tolist()
    return np.vectorize(_jf, otypes=[object])(a).tolist()


def _unjarr(data) -> np.ndarray:
    return np.array(np.vectorize(float, otypes=[float])(np.array(data, dtype=object)), dtype=float)


def _sanitize(f) -> np.ndarray:
    f = np.array(f, dtype=float).reshape(-1)
    f[~np.isfinite(f)] = np.inf
    return f


class ParticleSwarm:
    """Ask/tell particle swarm minimiser with explicit, checkpointable state.

    Parameters
    ----------
    lb, ub:
        Finite lower/upper bounds, 1-D, same shape, ``lb < ub`` element-wise.
    swarm_size:
        Number of particles (>= 2).
    max_iterations:
        Iterations after generation 0 (the initial swarm); at most
        ``swarm_size * (max_iterations + 1)`` evaluations. May be raised on a resumed run.
    seed:
        Seed of the ``PCG64`` generator.
    self_adjustment_weight, social_adjustment_weight:
        ``y1`` and ``y2`` (MATLAB default 1.49 each).
    inertia_range:
        ``(low, high)`` bounds of the adaptive inertia ``W``; ``W`` starts at ``high``.
    min_neighbors_fraction:
        In ``[0, 1]``; ``minN = max(2, floor(swarm_size * fraction))``.
    max_stall_iterations, function_tolerance:
        Stall stopping rule (see module docstring).
    objective_limit:
        Stop as soon as the best value is ``<=`` this (``None``: no limit).
    initial_swarm:
        ``(k, dim)`` points inside the bounds, ``k <= swarm_size``: the first ``k`` initial
        positions (``None``: all random).

    Usage::

        ps = ParticleSwarm(lb, ub, swarm_size=40, seed=1)
        while not ps.done:
            X = ps.ask()                      # (n, d) positions, any evaluation order
            ps.tell([fun(x) for x in X])      # fitness in the row order of X
        ps.best_x, ps.best_f
    """

    def __init__(self, lb: Sequence[float], ub: Sequence[float], *, swarm_size: int = 50,
                 max_iterations: int = 30, seed: int = 0, self_adjustment_weight: float = 1.49,
                 social_adjustment_weight: float = 1.49,
                 inertia_range: Sequence[float] = (0.1, 1.1),
                 min_neighbors_fraction: float = 0.25, max_stall_iterations: int = 20,
                 function_tolerance: float = 1e-6, objective_limit: Optional[float] = None,
                 initial_swarm=None):
        self.lb, self.ub = _check_bounds(lb, ub)
        self.swarm_size = _check_int("swarm_size", swarm_size, 2)
        self.max_iterations = _check_int("max_iterations", max_iterations, 0)
        self.seed = _check_int("seed", seed, 0)
        self.y1 = _check_float("self_adjustment_weight", self_adjustment_weight, low=0.0)
        self.y2 = _check_float("social_adjustment_weight", social_adjustment_weight, low=0.0)
        try:
            w_lo, w_hi = (float(w) for w in inertia_range)
        except (TypeError, ValueError):
            raise ValueError(f"inertia_range must be two numbers, got {inertia_range!r}") from None
        if not (math.isfinite(w_lo) and math.isfinite(w_hi) and 0.0 <= w_lo <= w_hi):
            raise ValueError(f"inertia_range must satisfy 0 <= low <= high, got {inertia_range!r}")
        self.inertia_range = (w_lo, w_hi)
        self.min_neighbors_fraction = _check_float(
            "min_neighbors_fraction", min_neighbors_fraction, low=0.0, high=1.0)
        self.max_stall_iterations = _check_int("max_stall_iterations", max_stall_iterations, 1)
        self.function_tolerance = _check_float("function_tolerance", function_tolerance, low=0.0)
        if objective_limit is not None:
            objective_limit = float(objective_limit)
            if math.isnan(objective_limit):
                raise ValueError("objective_limit must not be NaN")
        self.objective_limit = objective_limit

        n, d = self.swarm_size, self.lb.size
        self.min_neighbors = min(max(2, int(math.floor(n * self.min_neighbors_fraction))), n - 1)
        self.rng = np.random.Generator(np.random.PCG64(self.seed))
        span = self.ub - self.lb
        # Initial swarm, drawn in a fixed order: positions, then velocities.
        self.x = self.lb + span * self.rng.random((n, d))
        self.v = -span + 2.0 * span * self.rng.random((n, d))
        self.initial_swarm = None
        if initial_swarm is not None and len(initial_swarm):
            init = np.array(initial_swarm, dtype=float)
            if init.ndim != 2 or init.shape[1] != d or init.shape[0] > n:
                raise ValueError(f"initial_swarm must be (k, {d}) with k <= swarm_size, got shape {init.shape}")
            if not np.all(np.isfinite(init)) or np.any(init < self.lb) or np.any(init > self.ub):
                raise ValueError("initial_swarm points must be finite and inside the bounds")
            self.x[: init.shape[0]] = init
            self.initial_swarm = init
        self.p = self.x.copy()                  # personal best positions
        self.pf = np.full(n, np.inf)            # personal best values
        self.f = np.full(n, np.inf)             # values of the last evaluated generation
        self.best_x = self.x[0].copy()
        self.best_f = math.inf
        self.best_history: list[float] = []     # best value after each generation
        self.inertia = w_hi
        self.neighbors = self.min_neighbors     # N
        self.stall_counter = 0                  # c
        self.generation = -1                    # last completed generation
        self.n_evals = 0
        self.pending = True                     # self.x awaits evaluation
        self._stopped: Optional[str] = None

    # ----------------------------------------------------------------- properties
    @property
    def dim(self) -> int:
        return int(self.lb.size)

    def options(self) -> dict[str, Any]:
        """Constructor keyword arguments (JSON-serialisable) of this swarm."""
        return dict(
            swarm_size=self.swarm_size, max_iterations=self.max_iterations, seed=self.seed,
            self_adjustment_weight=self.y1, social_adjustment_weight=self.y2,
            inertia_range=list(self.inertia_range),
            min_neighbors_fraction=self.min_neighbors_fraction,
            max_stall_iterations=self.max_stall_iterations,
            function_tolerance=self.function_tolerance,
            objective_limit=None if self.objective_limit is None else _jf(self.objective_limit),
            **({} if self.initial_swarm is None else {"initial_swarm": self.initial_swarm.tolist()}),
        )

    @property
    def stop_reason(self) -> Optional[str]:
        """``None`` while running, else ``'objective_limit'``, ``'stall'`` or ``'max_iterations'``."""
        if self._stopped is not None:
            return self._stopped
        if self.generation >= self.max_iterations:
            return "max_iterations"
        return None

    @property
    def done(self) -> bool:
        return self.stop_reason is not None

    # ----------------------------------------------------------------- ask / tell
    def ask(self) -> np.ndarray:
        """Positions ``(swarm_size, dim)`` to evaluate next (a copy; idempotent until :meth:`tell`)."""
        if self.done:
            raise RuntimeError(f"the swarm has stopped ({self.stop_reason}); nothing to ask")
        if not self.pending:
            self._move()
            self.pending = True
        return self.x.copy()

    def tell(self, fitness) -> None:
        """Report objective values for the rows of the last :meth:`ask`, in the same order."""
        if self.done or not self.pending:
            raise RuntimeError("tell() without a pending ask()")
        f = _sanitize(fitness)
        if f.shape != (self.swarm_size,):
            raise ValueError(f"expected {self.swarm_size} fitness values, got {f.size}")
        self.pending = False
        self.f = f
        self.n_evals += f.size
        if self.generation < 0:                 # generation 0: the initial swarm
            self.p = self.x.copy()
            self.pf = f.copy()
            i = int(np.argmin(self.pf))
            self.best_f, self.best_x = float(self.pf[i]), self.p[i].copy()
        else:
            better = f < self.pf
            self.p[better] = self.x[better]
            self.pf[better] = f[better]
            i = int(np.argmin(self.pf))
            if self.pf[i] < self.best_f:        # flag = true
                self.best_f, self.best_x = float(self.pf[i]), self.p[i].copy()
                self.stall_counter = max(0, self.stall_counter - 1)
                self.neighbors = self.min_neighbors
            else:                               # flag = false
                self.stall_counter += 1
                self.neighbors = min(self.neighbors + self.min_neighbors, self.swarm_size - 1)
            # Inertia adapts every iteration from the stall counter (see module docstring).
            if self.stall_counter < 2:
                self.inertia *= 2.0
            elif self.stall_counter > 5:
                self.inertia /= 2.0
            self.inertia = min(max(self.inertia, self.inertia_range[0]), self.inertia_range[1])
        self.generation += 1
        self.best_history.append(self.best_f)
        self._check_stop()

    def _move(self) -> None:
        n, d = self.x.shape
        # Random draws in a fixed order and amount: neighbour keys, u1, u2.
        keys = self.rng.random((n, n - 1))
        u1 = self.rng.random((n, d))
        u2 = self.rng.random((n, d))
        # A random N-subset of the other particles: the N smallest keys; index j -> j + (j >= i).
        nb = np.argsort(keys, axis=1, kind="stable")[:, : self.neighbors]
        nb += nb >= np.arange(n)[:, None]
        social = nb[np.arange(n), np.argmin(self.pf[nb], axis=1)]
        g = self.p[social]
        self.v = self.inertia * self.v + self.y1 * u1 * (self.p - self.x) + self.y2 * u2 * (g - self.x)
        x = self.x + self.v
        out = (x < self.lb) | (x > self.ub)
        self.x = np.clip(x, self.lb, self.ub)
        self.v[out] = 0.0

    def _check_stop(self) -> None:
        k = self.generation
        if k >= self.max_iterations:   # reported by stop_reason; raising max_iterations resumes
            return
        if self.objective_limit is not None and self.best_f <= self.objective_limit:
            self._stopped = "objective_limit"
            return
        s = self.max_stall_iterations
        if k > s:
            # Window of the last s best values b[k-s+1..k]; b is non-increasing.
            oldest, now = self.best_history[k - s + 1], self.best_f
            change = abs(oldest - now) / max(1.0, abs(now))  # NaN (no stop) if both are inf
            if change <= self.function_tolerance:
                self._stopped = "stall"

    # ----------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """The whole state as JSON-serialisable data (non-finite floats as strings)."""
        return dict(
            version=STATE_VERSION,
            lb=_jarr(self.lb), ub=_jarr(self.ub), options=self.options(),
            rng=self.rng.bit_generator.state,
            x=_jarr(self.x), v=_jarr(self.v), p=_jarr(self.p), pf=_jarr(self.pf), f=_jarr(self.f),
            best_x=_jarr(self.best_x), best_f=_jf(self.best_f),
            best_history=[_jf(b) for b in self.best_history],
            inertia=self.inertia, neighbors=self.neighbors, stall_counter=self.stall_counter,
            generation=self.generation, n_evals=self.n_evals, pending=self.pending,
            stopped=self._stopped,
        )

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> "ParticleSwarm":
        """Rebuild a swarm from :meth:`state_dict` output (also after a JSON round trip)."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"unsupported ParticleSwarm state version {state.get('version')!r}")
        opts = dict(state["options"])
        if opts.get("objective_limit") is not None:
            opts["objective_limit"] = float(opts["objective_limit"])
        ps = cls(_unjarr(state["lb"]), _unjarr(state["ub"]), **opts)
        shape = (ps.swarm_size, ps.dim)
        for name in ("x", "v", "p"):
            a = _unjarr(state[name])
            if a.shape != shape:
                raise ValueError(f"state '{name}' has shape {a.shape}, expected {shape}")
            setattr(ps, name, a)
        ps.pf, ps.f = _unjarr(state["pf"]), _unjarr(state["f"])
        ps.best_x, ps.best_f = _unjarr(state["best_x"]), float(state["best_f"])
        ps.best_history = [float(b) for b in state["best_history"]]
        ps.inertia = float(state["inertia"])
        ps.neighbors = int(state["neighbors"])
        ps.stall_counter = int(state["stall_counter"])
        ps.generation = int(state["generation"])
        ps.n_evals = int(state["n_evals"])
        ps.pending = bool(state["pending"])
        ps._stopped = state["stopped"]
        ps.rng.bit_generator.state = state["rng"]
        return ps


@dataclasses.dataclass
class PSOResult:
    """Outcome of :func:`minimize`."""

    x: np.ndarray
    fun: float
    generations: int        # completed generations after generation 0
    n_evals: int
    stop_reason: str
    best_history: list


def _serial_evaluate(fun: Callable, X: np.ndarray) -> np.ndarray:
    return np.array([fun(x) for x in X], dtype=float)


def minimize(fun: Callable[[np.ndarray], float], lb, ub, *,
             evaluate: Optional[Callable[[Callable, np.ndarray], np.ndarray]] = None,
             **options) -> PSOResult:
    """Minimise ``fun`` over the box ``[lb, ub]``.

    ``evaluate(fun, X)`` returns the values of ``fun`` for the rows of ``X`` (default: a plain
    loop, exceptions propagate); use :mod:`lpv_mpc_av.parallel` evaluators to run in parallel.
    ``options`` are the :class:`ParticleSwarm` keyword arguments.
    """
    ps = ParticleSwarm(lb, ub, **options)
    evaluate = evaluate or _serial_evaluate
    while not ps.done:
        X = ps.ask()
        ps.tell(evaluate(fun, X))
    return PSOResult(x=ps.best_x.copy(), fun=ps.best_f, generations=ps.generation,
                     n_evals=ps.n_evals, stop_reason=ps.stop_reason,
                     best_history=list(ps.best_history))


# --------------------------------------------------------------------- validation
def _check_bounds(lb, ub) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo = np.array(lb, dtype=float)
        hi = np.array(ub, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("lb and ub must be numeric sequences") from None
    if lo.ndim != 1 or hi.ndim != 1 or lo.size == 0:
        raise ValueError(f"lb and ub must be non-empty 1-D, got shapes {lo.shape} and {hi.shape}")
    if lo.shape != hi.shape:
        raise ValueError(f"lb and ub differ in shape: {lo.shape} vs {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("lb and ub must be finite")
    bad = np.flatnonzero(~(lo < hi))
    if bad.size:
        raise ValueError(f"lb < ub is required; violated at indices {bad.tolist()}")
    return lo, hi


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    return int(value)


def _check_float(name: str, value, low: float = -math.inf, high: float = math.inf) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f"{name} must be finite and in [{low}, {high}], got {value}")
    return value
