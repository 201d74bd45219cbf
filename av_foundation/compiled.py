"""The one place that compiles: every numba kernel of the package is decorated with :func:`jit`.

numba's disk cache keys a kernel on the file that defines it. A kernel that calls a function of
another file (the delay compensator's RK4 calls :func:`av_foundation.model.rhs`), or reads a
constant imported from one (numba freezes globals into the machine code), would keep its old
machine code after an edit of that other file: stale physics, silently. So :func:`jit` keeps the
cache in a directory named by a digest over the source of every file that defines kernels (every
file of the package that imports this module) and of every module a kernel takes a name from (a
``from M import NAME`` whose NAME a jitted function reads): an edit of any of them is a new
directory and a cold compile, never a stale one. Other files do not change the digest.

- ``LPV_MPC_KERNELS=numpy`` runs every kernel's uncompiled source (the numpy reference path);
  :data:`COMPILED` says which path is in use.
- ``LPV_MPC_CACHE_DIR`` sets the cache's root (default ``$XDG_CACHE_HOME/lpv_mpc_av/numba``,
  ``~/.cache/...``); an unwritable root compiles in memory (slower start, same results).
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import re
import shutil
import types

PACKAGES = ("av_foundation", "av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av")
# a file that imports this module (any spelling) may define kernels
MARKER = re.compile(r"^\s*(?:from\s+av_foundation\.compiled\s+import\b|import\s+av_foundation\.compiled\b|"
                    r"from\s+av_foundation\s+import\s+(?:\(\s*)?(?:[\w\s,]*,\s*)?compiled\b)", re.M)
UNUSED_DAYS = 7.0  # a digest directory no process has used for this long is removed

try:  # pragma: no cover - which branch runs depends on the machine
    if os.environ.get("LPV_MPC_KERNELS", "numba") == "numpy":
        raise ImportError("numpy path selected by LPV_MPC_KERNELS=numpy")
    import numba
    import numba.core.config as _numba_config
    COMPILED = True
except ImportError:
    numba = None
    COMPILED = False


def _package_root() -> pathlib.Path:
    return pathlib.Path(__file__).resolve().parent.parent


def _module_file(root: pathlib.Path, module: str) -> pathlib.Path | None:
    """The source of a project module ``a.b.c`` under ``root`` (None: not one of PACKAGES)."""
    if module.split(".")[0] not in PACKAGES:
        return None
    base = root.joinpath(*module.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path.resolve()
    return None


# a top-level function decorated with jit / _jit / x.jit, up to the next line that starts in column 0
# with something other than a comment (its body)
_JITTED = re.compile(r"^@(?:\w+\.)?_?jit\b[^\n]*\n(?:@[^\n]*\n)*(def\b.*?)(?=^[^\s#)]|\Z)", re.M | re.S)
_JIT_CALL = re.compile(r"^\w+\s*=\s*(?:\w+\.)?_?jit\((\w+)\)", re.M)
_FROM_IMPORT = re.compile(r"^from\s+(\.*)([\w.]*)\s+import\s+(\([^)]*\)|[^\n]*)", re.M)
_IMPORT = re.compile(r"^import\s+([^\n]*)", re.M)
_NAME = re.compile(r"\b[A-Za-z_]\w*\b")


def kernel_dependencies(path: pathlib.Path, root: pathlib.Path, text: str | None = None) -> set[pathlib.Path]:
    """The project modules a kernel file's jitted functions take names from: for each name a
    jitted (top-level) function's source reads that the file imports (``from M import NAME``,
    ``from P import M``, ``import M``), the module M (or the submodule NAME itself). Read with
    regular expressions, not parsed: a name that only a comment of a kernel mentions counts too."""
    if text is None:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return set()
    path = path.resolve()
    here = path.parent.relative_to(root).parts if path.is_relative_to(root) else ()
    imported: dict[str, str] = {}  # local name -> module.NAME (or module)
    for dots, module, names in _FROM_IMPORT.findall(text):
        package = ".".join(here[:len(here) - len(dots) + 1]) if dots else ""
        module = ".".join(p for p in (package, module) if p)
        for item in names.strip("()").replace("\n", " ").split("#")[0].split(","):
            words = item.split()
            if words:
                imported[words[-1]] = f"{module}.{words[0]}"
    for names in _IMPORT.findall(text):
        for item in names.split("#")[0].split(","):
            words = item.split()  # `import a.b as m` binds m to a.b; `import a.b` binds a
            if len(words) == 3:
                imported[words[2]] = words[0]
            elif words:
                imported[words[0].split(".")[0]] = words[0].split(".")[0]
    bodies = _JITTED.findall(text)
    for name in _JIT_CALL.findall(text):  # kernel = jit(python_function)
        bodies += re.findall(rf"^(def\s+{name}\b.*?)(?=^[^\s#)]|\Z)", text, re.M | re.S)
    used = {n for body in bodies for n in _NAME.findall(body) if n in imported}
    out = set()
    for name in used:
        target = imported[name]
        found = _module_file(root, target) or _module_file(root, target.rpartition(".")[0])
        if found is not None:
            out.add(found)
    return out


def kernel_sources(root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Every source file that may define or call kernels under ``root`` (default: the tree this
    module is in): its compiled.py, each file of the package's Python packages that imports it
    and compiles a function with it,
    and the project modules their kernels take names from (:func:`kernel_dependencies`; read as
    text, nothing imported)."""
    root = (root or _package_root()).resolve()
    own = root / "av_foundation" / "compiled.py"
    files = {own.resolve() if own.is_file() else pathlib.Path(__file__).resolve()}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            try:
                text = path.read_text(encoding="utf-8", errors="replace")
                # a file that imports this module and compiles something (a module that only reads
                # COMPILED or CACHE_DIR defines no kernel)
                if "compiled" in text and MARKER.search(text) and (_JITTED.search(text) or _JIT_CALL.search(text)):
                    files.add(path.resolve())
                    files.update(kernel_dependencies(path, root, text))
            except OSError:
                continue
    return sorted(files)


def source_digest(files=None, root: pathlib.Path | None = None) -> str:
    """sha256 over the paths (relative to the package root) and contents of
    :func:`kernel_sources` (16 hex digits)."""
    root = (root or _package_root()).resolve()
    h = hashlib.sha256()
    for path in files if files is not None else kernel_sources(root):
        path = pathlib.Path(path).resolve()
        try:
            name = path.relative_to(root).as_posix()
        except ValueError:
            name = path.name
        h.update(name.encode() + b"\0")
        try:
            data = path.read_bytes()
        except OSError:
            data = b"<unreadable>"
        h.update(len(data).to_bytes(8, "little") + data)
    return h.hexdigest()[:16]


def _cache_root() -> pathlib.Path:
    env = os.environ.get("LPV_MPC_CACHE_DIR")
    if env:
        return pathlib.Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "lpv_mpc_av" / "numba"


def _prepare_cache() -> str | None:
    """The digest directory for this source tree (created, its use stamped); directories of other
    source trees unused for :data:`UNUSED_DAYS` are removed (never one in use: several checkouts or
    versions may share the root, and a process may be compiling into any of them). None if the
    root cannot be written (then kernels compile in memory)."""
    import time
    root = _cache_root()
    path = root / source_digest()
    try:
        path.mkdir(parents=True, exist_ok=True)
        (path / ".used").touch()
        cutoff = time.time() - UNUSED_DAYS * 86400.0
        for other in root.iterdir():
            stamp = other / ".used"
            try:
                if other != path and other.is_dir() and stamp.stat().st_mtime < cutoff:
                    shutil.rmtree(other, ignore_errors=True)
            except OSError:  # no stamp (being created) or removed meanwhile: leave it
                continue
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
