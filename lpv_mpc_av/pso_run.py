"""Checkpointed, resumable PSO driver (used by ``lpv-mpc tune``).

:func:`run_pso` runs :class:`lpv_mpc_av.pso.ParticleSwarm` generation by generation with any
evaluator from :mod:`lpv_mpc_av.parallel` and, after every generation, writes to ``out_dir``:

* ``state.json`` - checkpoint (atomic: temp file + ``os.replace``, then the mode of an ordinary
  file, 0666 less the umask): swarm state, history,
  counters and a *fingerprint* of the problem (bounds, swarm size, seed, names, PSO options and
  the caller's optional ``problem`` dict). ``resume=True`` continues from it to the
  bit-identical result of an uninterrupted run, and refuses a checkpoint whose fingerprint
  differs (:class:`CheckpointMismatch`). ``max_iterations`` is not part of the fingerprint:
  resuming with a larger value extends a finished run. The objective itself cannot be
  fingerprinted; describe it in ``problem`` (scenario, model, version, ...).
* ``history.csv`` - one row per generation: ``generation, best_f, mean_f, stall, n_evals,
  elapsed_s, n_failures`` and the best position so far, one column per name. ``mean_f`` is the
  mean of the finite values of that generation (penalties included), ``stall`` the adaptive
  stall counter ``c`` of the algorithm, ``elapsed_s`` the wall time summed over sessions.

and at the end (also after an interruption) ``convergence.png`` (best and mean fitness per
generation, log y axis when all values are positive). A tqdm bar shows one step per generation
with best/mean fitness, stall counter and evaluations per second.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import logging
import math
import os
import pathlib
import tempfile
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np
from tqdm.auto import tqdm

from .parallel import SerialEvaluator
from .pso import ParticleSwarm, _check_int

__all__ = ["run_pso", "RunResult", "CheckpointMismatch", "problem_fingerprint",
           "load_checkpoint", "STATE_FILE", "HISTORY_FILE", "PLOT_FILE"]

log = logging.getLogger(__name__)

STATE_FILE = "state.json"
HISTORY_FILE = "history.csv"
PLOT_FILE = "convergence.png"
CHECKPOINT_FORMAT = "lpv_mpc_av.pso_run/1"
BASE_COLUMNS = ("generation", "best_f", "mean_f", "stall", "n_evals", "elapsed_s", "n_failures")


class CheckpointMismatch(ValueError):
    """The checkpoint in ``out_dir`` belongs to a different problem."""


@dataclasses.dataclass
class RunResult:
    """Outcome of :func:`run_pso`."""

    x: np.ndarray                 # best position
    f: float                      # best objective value
    names: list                   # one name per coordinate of x
    history: list                 # one dict per generation (columns of history.csv)
    n_evals: int
    elapsed_s: float              # wall time summed over all sessions of the run
    generations: int              # completed generations after generation 0
    stop_reason: Optional[str]    # 'max_iterations', 'stall', 'objective_limit', 'callback'
    n_failures: int               # evaluations that got the evaluator's penalty
    out_dir: pathlib.Path

    def best(self) -> dict:
        """The best position as ``{name: value}``."""
        return dict(zip(self.names, self.x.tolist()))


def problem_fingerprint(lb, ub, *, swarm_size: int, seed: int, names: Sequence[str],
                        problem: Optional[dict] = None, **pso_options) -> dict:
    """JSON-normalised description of a run; equal fingerprints mean "same problem"."""
    ps = ParticleSwarm(lb, ub, swarm_size=swarm_size, seed=seed, **pso_options)
    options = ps.options()
    for key in ("max_iterations", "seed", "swarm_size"):  # top-level / not part of the identity
        options.pop(key)
    fp = dict(lb=ps.lb.tolist(), ub=ps.ub.tolist(), swarm_size=ps.swarm_size, seed=ps.seed,
              names=list(names), options=options, problem=problem)
    try:
        return json.loads(json.dumps(fp, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"problem must be JSON-serialisable (finite numbers): {exc}") from None


def _digest(fp: dict) -> str:
    return hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()


def load_checkpoint(out_dir) -> dict:
    """Read ``out_dir/state.json``."""
    with open(pathlib.Path(out_dir) / STATE_FILE, encoding="utf-8") as fh:
        state = json.load(fh)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{out_dir}/{STATE_FILE} is not a {CHECKPOINT_FORMAT} checkpoint")
    return state


def _jnum(value):
    value = float(value)
    return value if math.isfinite(value) else repr(value)


def _file_mode() -> int:
    """The mode of a file created with open(): 0666 less the process's umask (0644 under 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _atomic_write(path: pathlib.Path, write: Callable[[Any], None], binary: bool = False) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8", "newline": ""})) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        os.chmod(path, _file_mode())  # mkstemp creates 0600: the outputs are ordinary files
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _write_history(path: pathlib.Path, history: list, names: list) -> None:
    def write(fh):
        w = csv.writer(fh)
        w.writerow(list(BASE_COLUMNS) + names)
        for row in history:
            w.writerow([row[c] for c in BASE_COLUMNS] + [row[n] for n in names])
    _atomic_write(path, write)


def _plot(path: pathlib.Path, history: list) -> None:
    fig = convergence_figure(history)
    _atomic_write(path, lambda fh: fig.savefig(fh, format="png"), binary=True)


def convergence_figure(history: list):
    """Best and mean fitness per generation (a matplotlib Figure; generation ticks are integers)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    gen = [r["generation"] for r in history]
    best = np.array([r["best_f"] for r in history], dtype=float)
    mean = np.array([r["mean_f"] for r in history], dtype=float)
    fig = Figure(figsize=(7, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(gen, mean, label="mean fitness", color="tab:gray", marker=".", lw=1)
    ax.plot(gen, best, label="best fitness", color="tab:blue", marker="o", ms=3, lw=2)
    shown = np.concatenate([best, mean])
    shown = shown[np.isfinite(shown)]
    if shown.size and np.all(shown > 0):
        ax.set_yscale("log")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # generations are whole numbers
    ax.set_xlabel("generation")
    ax.set_ylabel("objective")
    ax.set_title("PSO convergence")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def _decode_row(row: dict) -> dict:
    return {k: (v if k in ("generation", "stall", "n_evals", "n_failures") else float(v))
            for k, v in row.items()}


def run_pso(objective: Callable[[np.ndarray], float], lb, ub, *, swarm_size: int,
            max_iterations: int, seed: int, evaluator: Optional[Callable] = None,
            out_dir, resume: bool = False, names: Optional[Sequence[str]] = None,
            progress: bool = True, on_generation: Optional[Callable[[dict], Any]] = None,
            problem: Optional[dict] = None, overwrite: bool = False, **pso_options) -> RunResult:
    """Minimise ``objective`` over ``[lb, ub]`` with checkpoints in ``out_dir``.

    ``evaluator(objective, X)`` evaluates the rows of ``X`` (default
    :class:`~lpv_mpc_av.parallel.SerialEvaluator`; the caller closes its own evaluator).
    ``names`` label the coordinates (default ``x0, x1, ...``). ``on_generation(row)`` is called
    after each generation's checkpoint with that generation's history row; returning ``True``
    stops the run (``stop_reason='callback'``), an exception propagates with the checkpoint
    intact. ``pso_options`` go to :class:`~lpv_mpc_av.pso.ParticleSwarm` (and into the
    fingerprint). An existing checkpoint is only continued with ``resume=True`` and only
    replaced with ``overwrite=True``; ``resume=True`` without a checkpoint starts afresh.
    """
    out = pathlib.Path(out_dir)
    max_iterations = _check_int("max_iterations", max_iterations, 0)
    d = np.asarray(lb, dtype=float).reshape(-1).size
    names = [f"x{i}" for i in range(d)] if names is None else [str(n) for n in names]
    if len(names) != d or len(set(names)) != d:
        raise ValueError(f"names must be {d} distinct strings, got {names!r}")
    clash = sorted(set(names) & set(BASE_COLUMNS))
    if clash:
        raise ValueError(f"names {clash} clash with history columns {BASE_COLUMNS}")
    fp = problem_fingerprint(lb, ub, swarm_size=swarm_size, seed=seed, names=names,
                             problem=problem, **pso_options)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / STATE_FILE

    history: list[dict] = []
    n_evals = n_failures = 0
    elapsed0 = 0.0
    stop_reason: Optional[str] = None
    if state_path.exists() and resume:
        ck = load_checkpoint(out)
        if ck["fingerprint_sha256"] != _digest(fp):
            diff = sorted(k for k in set(fp) | set(ck["fingerprint"])
                          if fp.get(k) != ck["fingerprint"].get(k))
            raise CheckpointMismatch(
                f"{state_path} is from a different problem (differs in: {', '.join(diff)}); "
                "use another out_dir, or resume=False with overwrite=True to start over")
        swarm = ParticleSwarm.from_state_dict(ck["swarm"])
        history = [_decode_row(r) for r in ck["history"]]
        n_evals, n_failures, elapsed0 = ck["n_evals"], ck["n_failures"], float(ck["elapsed_s"])
        log.info("resuming %s at generation %d", state_path, swarm.generation)
    elif state_path.exists() and not overwrite:
        raise FileExistsError(
            f"{state_path} exists: pass resume=True to continue it or overwrite=True to replace it")
    else:
        if resume:
            log.info("no checkpoint in %s; starting a new run", out)
        swarm = ParticleSwarm(lb, ub, swarm_size=swarm_size, seed=seed, **pso_options)
    swarm.max_iterations = max_iterations

    own_evaluator = evaluator is None
    evaluator = SerialEvaluator() if own_evaluator else evaluator
    t_start = time.perf_counter()

    def checkpoint() -> None:
        state = dict(
            format=CHECKPOINT_FORMAT, fingerprint=fp, fingerprint_sha256=_digest(fp),
            swarm=swarm.state_dict(),
            history=[{k: _jnum(v) if isinstance(v, float) else v for k, v in r.items()} for r in history],
            n_evals=n_evals, n_failures=n_failures,
            elapsed_s=elapsed0 + time.perf_counter() - t_start,
            done=swarm.done or stop_reason is not None, stop_reason=stop_reason or swarm.stop_reason,
            best=dict(f=_jnum(swarm.best_f), x=dict(zip(names, swarm.best_x.tolist()))),
        )
        _atomic_write(state_path, lambda fh: json.dump(state, fh, indent=1, allow_nan=False))

    bar = tqdm(total=swarm.max_iterations + 1, initial=len(history), desc="PSO", unit="gen",
               disable=not progress, dynamic_ncols=True)

    def postfix(row: dict, rate: float) -> None:
        bar.set_postfix(best=f"{row['best_f']:.6g}", mean=f"{row['mean_f']:.4g}",
                        stall=row["stall"], evals_s=f"{rate:.3g}", refresh=False)

    try:
        if history:
            postfix(history[-1], math.nan)
        while not swarm.done:
            X = swarm.ask()
            failures_before = getattr(evaluator, "n_failures", 0)
            t0 = time.perf_counter()
            fitness = np.asarray(evaluator(objective, X), dtype=float)
            rate = X.shape[0] / max(time.perf_counter() - t0, 1e-12)
            n_failures += getattr(evaluator, "n_failures", 0) - failures_before
            swarm.tell(fitness)
            n_evals += X.shape[0]
            finite = swarm.f[np.isfinite(swarm.f)]
            row = dict(generation=swarm.generation, best_f=float(swarm.best_f),
                       mean_f=float(finite.mean()) if finite.size else math.nan,
                       stall=swarm.stall_counter, n_evals=n_evals,
                       elapsed_s=elapsed0 + time.perf_counter() - t_start, n_failures=n_failures)
            row.update(zip(names, swarm.best_x.tolist()))
            history.append(row)
            checkpoint()
            _write_history(out / HISTORY_FILE, history, names)
            bar.update(1)
            postfix(row, rate)
            if on_generation is not None and on_generation(dict(row)) is True:
                stop_reason = "callback"
                checkpoint()
                break
    finally:
        bar.close()
        if own_evaluator:
            evaluator.close()
        if history:
            _write_history(out / HISTORY_FILE, history, names)
            _plot(out / PLOT_FILE, history)

    return RunResult(x=swarm.best_x.copy(), f=float(swarm.best_f), names=names, history=history,
                     n_evals=n_evals, elapsed_s=elapsed0 + time.perf_counter() - t_start,
                     generations=swarm.generation, stop_reason=stop_reason or swarm.stop_reason,
                     n_failures=n_failures, out_dir=out)
