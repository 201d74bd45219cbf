"""The one place that compiles: every numba kernel of the package is decorated with :func:`jit`.

numba's disk cache keys a kernel on the file that defines it. A kernel that calls a function of
another file (the delay compensator's RK4 calls :func:`av_foundation.model.rhs`) would keep its old
machine code after an edit of that other file: stale physics, silently. So :func:`jit` keeps the
cache in a directory named by a digest over the source of every file that defines kernels (every
file of the package that imports this module): an edit of any of them is a new directory and a
cold compile, never a stale one.

- ``LPV_MPC_KERNELS=numpy`` runs every kernel's uncompiled source (the numpy reference path);
  :data:`COMPILED` says which path is in use.
- ``LPV_MPC_CACHE_DIR`` sets the cache's root (default ``$XDG_CACHE_HOME/lpv_mpc_av/numba``,
  ``~/.cache/...``); an unwritable root compiles in memory (slower start, same results).
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import types

PACKAGES = ("av_foundation", "av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av")
MARKER = "av_foundation.compiled import"  # a file that imports this module may define kernels
KEEP_CACHES = 4  # digest directories kept (the newest); older ones are removed

try:  # pragma: no cover - which branch runs depends on the machine
    if os.environ.get("LPV_MPC_KERNELS", "numba") == "numpy":
        raise ImportError("numpy path selected by LPV_MPC_KERNELS=numpy")
    import numba
    import numba.core.config as _numba_config
    COMPILED = True
except ImportError:
    numba = None
    COMPILED = False


def kernel_sources(root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Every source file that may define or call kernels: this file and each file of the
    package's Python packages that imports it (read as text, nothing imported)."""
    root = root or pathlib.Path(__file__).resolve().parent.parent
    files = [pathlib.Path(__file__).resolve()]
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            try:
                if MARKER in path.read_text(encoding="utf-8", errors="replace"):
                    files.append(path.resolve())
            except OSError:
                continue
    return sorted(set(files))


def source_digest(files=None) -> str:
    """sha256 over the names and contents of :func:`kernel_sources` (16 hex digits)."""
    h = hashlib.sha256()
    for path in files if files is not None else kernel_sources():
        h.update(path.name.encode())
        try:
            h.update(path.read_bytes())
        except OSError:
            h.update(b"<unreadable>")
    return h.hexdigest()[:16]


def _cache_root() -> pathlib.Path:
    env = os.environ.get("LPV_MPC_CACHE_DIR")
    if env:
        return pathlib.Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "lpv_mpc_av" / "numba"


def _prepare_cache() -> str | None:
    """The digest directory for this source tree (created), older ones pruned; None if the root
    cannot be written (then kernels compile in memory)."""
    root = _cache_root()
    path = root / source_digest()
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".writable"
        probe.touch()
        others = sorted((p for p in root.iterdir() if p.is_dir() and p != path),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for old in others[KEEP_CACHES - 1:]:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return None
    return str(path)


CACHE_DIR = _prepare_cache() if COMPILED else None


def jit(fn):
    """``numba.njit(cache=True, nogil=True)`` with the cache in :data:`CACHE_DIR`; without numba
    (or with ``LPV_MPC_KERNELS=numpy``) the function itself."""
    if not COMPILED:
        return fn
    if CACHE_DIR is None:
        return numba.njit(cache=False, nogil=True)(fn)
    saved = _numba_config.CACHE_DIR
    _numba_config.CACHE_DIR = CACHE_DIR  # read once, when the dispatcher's cache locator is made
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    finally:
        _numba_config.CACHE_DIR = saved


def vectorised(fn):
    """The uncompiled source of a kernel: the same expressions, callable on numpy arrays (kernels
    it calls are taken uncompiled too)."""
    py = getattr(fn, "py_func", None)
    if py is None:
        return fn
    g = dict(py.__globals__)
    for k, v in py.__globals__.items():
        if getattr(v, "py_func", None) is not None:
            g[k] = v.py_func
    return types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, py.__closure__)
