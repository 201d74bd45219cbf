"""Evaluators: compute an objective for every row of a matrix, serially or in parallel.

An evaluator is a callable ``evaluate(fun, X) -> np.ndarray`` returning ``fun(X[i])`` as
floats in the row order of ``X``, whatever the completion order. It never changes *which*
points are evaluated, so with :mod:`lpv_mpc_av.pso` the result is bit-identical for any
evaluator and worker count (given a deterministic ``fun``).

Failures do not stop a run: if ``fun`` raises an ``Exception`` or returns something that is
not a finite number for a row, that row gets the caller's finite ``penalty`` (default
``1e10``), ``n_failures`` is incremented and the message is kept in ``errors`` (last
:data:`MAX_ERRORS`) and logged. If a worker process dies (e.g. a segfault in a solver), the
rows it may have held are re-evaluated one per task on a fresh pool/cluster worker and only
the rows that fail again get the penalty. Other infrastructure errors (e.g. an objective that
cannot be pickled) are usage errors and propagate.

* :class:`SerialEvaluator` - in this process.
* :class:`ProcessPoolEvaluator` - ``concurrent.futures.ProcessPoolExecutor`` with the
  ``spawn`` (default) or ``forkserver`` start method (``fork`` is unsafe in a process with
  threads). ``fun`` and its arguments must be picklable: a module-level function or an
  instance of a module-level class.
* :class:`DaskEvaluator` - a ``dask.distributed`` cluster (optional dependency:
  ``pip install lpv_mpc_av[dask]``).

Rows are split into contiguous chunks of balanced size (``numpy.array_split``), by default one
chunk per worker, so each worker receives a share differing by at most one row.

An objective made of independent parts (a :class:`PartedObjective`, e.g. one closed loop per plant
of an ensemble) is evaluated part by part: every evaluator turns the ``n`` rows of ``X`` into
``n * n_parts`` tasks (row ``i``, part ``j``: task ``i * n_parts + j``), evaluates them as above
(a failing part gets the penalty, its row the combination of its parts) and returns
``combine(values of row i's parts)`` in the row order of ``X``: the same numbers in the same order
for any evaluator and worker count, so the result stays bit-identical.
"""
from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import multiprocessing
import pickle
import os
from typing import Any, Callable, Optional, Sequence

import numpy as np

__all__ = ["Evaluator", "SerialEvaluator", "ProcessPoolEvaluator", "DaskEvaluator", "PartedObjective",
           "DEFAULT_PENALTY", "MAX_ERRORS"]

log = logging.getLogger(__name__)

DEFAULT_PENALTY = 1e10
MAX_ERRORS = 20


def _eval_one(fun: Callable, x: np.ndarray) -> tuple[float, Optional[str]]:
    """``(value, None)`` on success, ``(nan, message)`` on an exception or non-finite value."""
    try:
        value = float(fun(x))
    except Exception as exc:  # noqa: BLE001 - any failure of one evaluation is recorded
        return math.nan, f"{type(exc).__name__}: {exc}"
    if not math.isfinite(value):
        return math.nan, f"non-finite objective value {value!r}"
    return value, None


class PartedObjective:
    """An objective that is a combination of ``n_parts`` independent evaluations.

    Subclasses define ``n_parts``, ``evaluate_part(j, x) -> float`` and ``combine(values) -> float``
    (``values``: the ``n_parts`` part values of one point, in part order). Called directly, it
    evaluates its parts in turn; the evaluators of this module spread the parts as separate tasks.
    """

    n_parts: int = 1

    def evaluate_part(self, j: int, x: np.ndarray) -> float:
        raise NotImplementedError

    def combine(self, values: np.ndarray) -> float:
        raise NotImplementedError

    def __call__(self, x) -> float:
        return float(self.combine(np.array([self.evaluate_part(j, x) for j in range(self.n_parts)], dtype=float)))


class _Part:
    """Task function of a parted objective: row ``[x..., j]`` -> part ``j`` at ``x``."""

    def __init__(self, objective: PartedObjective):
        self.objective = objective

    def __call__(self, row) -> float:
        return self.objective.evaluate_part(int(row[-1]), np.asarray(row[:-1]))


def _eval_chunk(fun: Callable, X: np.ndarray) -> list[tuple[float, Optional[str]]]:
    """Worker task: evaluate the rows of one chunk."""
    return [_eval_one(fun, x) for x in X]


class Evaluator:
    """Base class: failure handling, chunking and the context-manager protocol.

    Subclasses implement ``_map(fun, chunks)`` returning, per chunk, either the list of
    ``(value, error)`` pairs or the ``BaseException`` that stopped the chunk's task.
    """

    def __init__(self, penalty: float = DEFAULT_PENALTY):
        penalty = float(penalty)
        if not math.isfinite(penalty):
            raise ValueError(f"penalty must be finite, got {penalty!r}")
        self.penalty = penalty
        self.n_failures = 0
        self.n_evals = 0
        self.errors: list[str] = []

    # -- subclass interface
    def _n_chunks(self, n_rows: int) -> int:
        return 1

    def _map(self, fun: Callable, chunks: Sequence[np.ndarray]) -> list:
        raise NotImplementedError

    # -- public
    def __call__(self, fun: Callable, X) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if isinstance(fun, PartedObjective):
            m = int(fun.n_parts)
            n = X.shape[0]
            tasks = np.column_stack([np.repeat(X, m, axis=0), np.tile(np.arange(m, dtype=float), n)])
            values = self._evaluate(_Part(fun), tasks).reshape(n, m)
            return np.array([fun.combine(v) for v in values], dtype=float)
        return self._evaluate(fun, X)

    def _evaluate(self, fun: Callable, X: np.ndarray) -> np.ndarray:
        n = X.shape[0]
        out = np.empty(n)
        if n == 0:
            return out
        idx = np.array_split(np.arange(n), max(1, min(n, self._n_chunks(n))))
        results = self._map(fun, [X[i] for i in idx])
        retry: list[int] = []
        for rows, res in zip(idx, results):
            if isinstance(res, BaseException):
                log.warning("evaluation task of %d rows failed (%s: %s); retrying them one by one",
                            rows.size, type(res).__name__, res)
                retry.extend(rows.tolist())
                continue
            self._store(out, rows, res)
        if retry:
            singles = self._map(fun, [X[i : i + 1] for i in retry])
            for i, res in zip(retry, singles):
                if isinstance(res, BaseException):
                    res = [(math.nan, f"worker failure: {type(res).__name__}: {res}")]
                self._store(out, np.array([i]), res)
        self.n_evals += n
        return out

    def _store(self, out: np.ndarray, rows: np.ndarray, res) -> None:
        for i, (value, err) in zip(rows, res):
            if err is None:
                out[i] = value
                continue
            out[i] = self.penalty
            self.n_failures += 1
            msg = f"row {int(i)}: {err}"
            self.errors = (self.errors + [msg])[-MAX_ERRORS:]
            log.warning("objective failed, penalty %g used: %s", self.penalty, msg)

    def close(self) -> None:
        """Release workers (no-op for the serial evaluator)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialEvaluator(Evaluator):
    """Evaluate in the calling process, row by row."""

    def _map(self, fun, chunks):
        return [_eval_chunk(fun, c) for c in chunks]


class ProcessPoolEvaluator(Evaluator):
    """Evaluate in a pool of ``workers`` processes (default: CPU count).

    ``start_method`` is ``"spawn"`` (default) or ``"forkserver"``; ``chunks_per_worker`` > 1
    gives smaller chunks, for better balance when evaluation times vary. The pool is started on
    first use and lives until :meth:`close` (or the end of a ``with`` block).
    """

    def __init__(self, workers: Optional[int] = None, *, penalty: float = DEFAULT_PENALTY,
                 start_method: str = "spawn", chunks_per_worker: int = 1):
        super().__init__(penalty)
        if workers is None:
            workers = os.cpu_count() or 1
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        if start_method not in ("spawn", "forkserver"):
            raise ValueError(f"start_method must be 'spawn' or 'forkserver', got {start_method!r}")
        if not isinstance(chunks_per_worker, int) or chunks_per_worker < 1:
            raise ValueError(f"chunks_per_worker must be a positive integer, got {chunks_per_worker!r}")
        self.workers = workers
        self.start_method = start_method
        self.chunks_per_worker = chunks_per_worker
        self._pool: Optional[cf.ProcessPoolExecutor] = None

    def _executor(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            ctx = multiprocessing.get_context(self.start_method)
            self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._pool

    def _n_chunks(self, n_rows: int) -> int:
        return self.workers * self.chunks_per_worker

    def _map(self, fun, chunks):
        # An objective that cannot be pickled is a usage error. Checked here, before anything is
        # queued: a pickling failure inside the executor's feeder thread can leave the pool
        # unable to shut down (seen as a hang at close).
        try:
            pickle.dumps(fun)
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            raise TypeError(f"the objective must be picklable for worker processes: {exc}") from exc
        futures = [self._executor().submit(_eval_chunk, fun, c) for c in chunks]
        results: list[Any] = []
        broken = False
        for fut in futures:
            try:
                results.append(fut.result())
            except cf.process.BrokenProcessPool as exc:  # a worker died
                broken = True
                results.append(exc)
            # Anything else (fun cannot be pickled, ...) is a usage error and propagates.
        if broken:
            self._shutdown(wait=True)  # a broken pool ends at once; reap its processes
            if all(c.shape[0] == 1 for c in chunks):
                # Single-row retry: run the affected rows one at a time (a fresh pool after
                # each crash) so a crashing row cannot take innocent rows with it.
                results = [self._isolated(fun, c) if isinstance(r, BaseException) else r
                           for c, r in zip(chunks, results)]
        return results

    def _isolated(self, fun, chunk):
        try:
            return self._executor().submit(_eval_chunk, fun, chunk).result()
        except cf.process.BrokenProcessPool as exc:
            self._shutdown(wait=True)  # a broken pool ends at once; reap its processes
            return exc

    def _shutdown(self, wait: bool) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=True)
            self._pool = None

    def close(self) -> None:
        self._shutdown(wait=True)


class DaskEvaluator(Evaluator):
    """Evaluate on a ``dask.distributed`` cluster.

    ``address_or_client`` is a ``distributed.Client`` (used, not closed), a scheduler address
    such as ``"tcp://127.0.0.1:8786"`` (a client is opened and closed by this evaluator), or
    ``None`` for a private ``LocalCluster`` on 127.0.0.1 without dashboard (closed on
    :meth:`close`). ``chunks`` defaults to the total number of worker threads.
    """

    def __init__(self, address_or_client: Any = None, *, penalty: float = DEFAULT_PENALTY,
                 chunks: Optional[int] = None, n_workers: Optional[int] = None):
        super().__init__(penalty)
        try:
            import distributed
        except ImportError as exc:
            raise ImportError(
                "DaskEvaluator needs dask.distributed: pip install 'lpv_mpc_av[dask]' "
                "(or pip install 'dask[distributed]')") from exc
        if chunks is not None and (not isinstance(chunks, int) or chunks < 1):
            raise ValueError(f"chunks must be a positive integer, got {chunks!r}")
        self.chunks = chunks
        self._cluster = None
        self._own_client = True
        if isinstance(address_or_client, distributed.Client):
            self.client = address_or_client
            self._own_client = False
        elif address_or_client is None:
            self._cluster = distributed.LocalCluster(
                host="127.0.0.1", n_workers=n_workers, threads_per_worker=1, processes=True,
                dashboard_address=None)
            self.client = distributed.Client(self._cluster)
        elif isinstance(address_or_client, str):
            self.client = distributed.Client(address_or_client)
        else:
            raise TypeError("address_or_client must be a distributed.Client, an address string or None")

    def _n_chunks(self, n_rows: int) -> int:
        if self.chunks is not None:
            return self.chunks
        workers = self.client.scheduler_info().get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))

    def _map(self, fun, chunks):
        from distributed import KilledWorker

        futures = self.client.map(_eval_chunk, [fun] * len(chunks), chunks, pure=False)
        results: list[Any] = []
        for fut in futures:
            try:
                results.append(fut.result())
            except KilledWorker as exc:  # the task's workers died; other errors propagate
                results.append(exc)
        return results

    def close(self) -> None:
        if self._own_client and self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
