"""Compiled code never runs stale physics (av_foundation/compiled.py).

numba caches a kernel keyed on its own file only; the package keys the whole cache on a digest of
every kernel source. Here, on a copy of the five packages: the digest changes with an edit of any
kernel source (and of a module whose constant a kernel reads), not with an edit of another file;
and after an edit of av_foundation/model.py both compiled users of the model, model.rk4 and the
delay compensator's rk4_servo (lpv_mpc_controller/delay.py, which calls model.rhs from another
file), follow the edit from the same cache directory, equal to a cold compile.
"""
import json
import os
import pathlib
import shutil
import subprocess
import sys

import pytest

from av_foundation import compiled

ROOT = pathlib.Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc")


def copy_tree(dest: pathlib.Path) -> pathlib.Path:
    for pkg in compiled.PACKAGES:
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=IGNORE)
    return dest


@pytest.fixture
def tree(tmp_path):
    return copy_tree(tmp_path / "tree")


def append(path: pathlib.Path, text: str) -> str:
    old = path.read_text()
    path.write_text(old + text)
    return old


def defines_kernels(text: str) -> bool:
    """A file that compiles something, found another way than compiled.py's MARKER."""
    return any(s in text for s in ("@jit\n", "@_jit\n", "= _jit(", "= jit("))


# ------------------------------------------------------------------ kernel_sources, source_digest
def test_every_file_that_compiles_is_a_kernel_source(tree):
    sources = set(compiled.kernel_sources(tree))
    compiling = {p.resolve() for pkg in compiled.PACKAGES for p in (tree / pkg).rglob("*.py")
                 if defines_kernels(p.read_text())}
    assert compiling and compiling <= sources, sorted(map(str, compiling - sources))
    assert (tree / "av_foundation" / "compiled.py").resolve() in sources
    assert all(p.is_relative_to(tree.resolve()) for p in sources), "a source outside the copied tree"


def test_the_digest_changes_with_every_kernel_source_and_no_other_file(tree):
    base = compiled.source_digest(root=tree)
    sources = set(compiled.kernel_sources(tree))
    others = [p for pkg in compiled.PACKAGES for p in sorted((tree / pkg).rglob("*.py")) if p.resolve() not in sources]
    assert others, "every file is a kernel source: the digest would change on any edit"
    for path in sorted(sources):
        old = append(path, "\n# an edit\n")
        assert compiled.source_digest(root=tree) != base, f"{path.name} edited, digest unchanged"
        path.write_text(old)
    for path in others:
        old = append(path, "\n# an edit\n")
        assert compiled.source_digest(root=tree) == base, f"{path.relative_to(tree)} is not a kernel source"
        path.write_text(old)
    assert compiled.source_digest(root=tree) == base


def test_the_digest_does_not_depend_on_where_the_tree_is(tree, tmp_path):
    other = copy_tree(tmp_path / "elsewhere" / "tree")
    assert compiled.source_digest(root=tree) == compiled.source_digest(root=other)
    (other / "av_foundation" / "model.py").rename(other / "av_foundation" / "model_moved.py")
    assert compiled.source_digest(root=tree) != compiled.source_digest(root=other)


@pytest.mark.parametrize("spelling", ["from av_foundation.compiled import jit",
                                      "from av_foundation import compiled",
                                      "from av_foundation import (model,\n    compiled)",
                                      "import av_foundation.compiled"])
def test_a_new_file_that_imports_compiled_is_a_kernel_source(tree, spelling):
    """A file that imports compiled, however spelt, and compiles a function with it is a kernel
    source; one that only reads a flag of it (COMPILED, CACHE_DIR) or imports something else is not."""
    new = tree / "av_plant_sim" / "new_kernels.py"
    jit = "jit" if spelling.endswith("import jit") else "compiled.jit"
    new.write_text(f"{spelling}\n\n\n@{jit}\ndef f(x):\n    return x + 1.0\n")
    assert new.resolve() in compiled.kernel_sources(tree)
    new.write_text(f"{spelling}\n\nUSE = compiled.COMPILED\n")
    assert new.resolve() not in compiled.kernel_sources(tree)
    new.write_text("from av_foundation import model\n")
    assert new.resolve() not in compiled.kernel_sources(tree)


KERNEL_FILE = '''"""A kernel that reads constants imported from other modules."""
from av_foundation.compiled import jit
from av_foundation.gains_x import GAIN
from av_foundation.params import VehicleParams
from av_foundation.waypoints import Waypoints as W  # noqa: F401
from .offsets_x import OFFSET


def describe():
    return VehicleParams()


@jit
def scaled(x):
    return GAIN * x + OFFSET


def _shifted(x):
    return x + OFFSET2


shifted = jit(_shifted)
'''


def test_modules_whose_names_a_kernel_reads_are_kernel_sources(tree):
    (tree / "av_foundation" / "gains_x.py").write_text("GAIN = 2.0\n")
    (tree / "av_plant_sim" / "offsets_x.py").write_text("OFFSET = 1.0\n")
    (tree / "av_plant_sim" / "offsets2_x.py").write_text("OFFSET2 = 3.0\n")
    (tree / "av_plant_sim" / "k_x.py").write_text(
        KERNEL_FILE.replace("from .offsets_x import OFFSET\n",
                            "from .offsets_x import OFFSET\nfrom av_plant_sim.offsets2_x import OFFSET2\n"))
    sources = {p.relative_to(tree.resolve()).as_posix() for p in compiled.kernel_sources(tree)}
    assert {"av_plant_sim/k_x.py", "av_foundation/gains_x.py", "av_plant_sim/offsets_x.py",
            "av_plant_sim/offsets2_x.py"} <= sources, sorted(sources)
    assert "av_foundation/params.py" not in sources  # VehicleParams: read outside the kernels only
    base = compiled.source_digest(root=tree)
    (tree / "av_foundation" / "gains_x.py").write_text("GAIN = 2.5\n")
    assert compiled.source_digest(root=tree) != base


# ------------------------------------------------------------------ the compiled users follow an edit
PROBE = r'''
import json, sys
from av_foundation import compiled, model
from av_foundation.params import VehicleParams
from lpv_mpc_controller import delay

P = model.params_tuple(VehicleParams())
x = (12.0, 0.4, 0.2, 0.15, 3.0, -1.0)
users = {"rk4": (model.rk4, (*x, 0.08, 0.5, 0.05, 4, P)),
         "rk4_servo": (delay.rk4_servo, (*x, 0.02, 0.08, 0.5, 0.05, 4, 0.1, 0.0, 0.0, 0.0, P))}
out = {"compiled": compiled.COMPILED, "cache_dir": compiled.CACHE_DIR}
for name, (fn, args) in users.items():
    out[name] = [float(v) for v in fn(*args)]
    stats = getattr(fn, "stats", None)
    out[name + "_cache_hits"] = sum(stats.cache_hits.values()) if stats else None
    out[name + "_file"] = fn.py_func.__code__.co_filename
print(json.dumps(out))
'''
EDIT = ("            (fyr + fyf * cd) / m - r * vx,\n", "            (fyr + fyf * cd) / m * 1.01 - r * vx,\n")


def probe(tree: pathlib.Path, cache: pathlib.Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LPV_MPC_KERNELS", "NUMBA_CACHE_DIR")}
    env.update(PYTHONPATH=str(tree), LPV_MPC_CACHE_DIR=str(cache), NUMBA_DISABLE_JIT="0")
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=tree, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_both_compiled_users_of_the_model_follow_an_edit_from_the_same_cache(tmp_path):
    pytest.importorskip("numba", reason="numba is absent: nothing is compiled, nothing can be stale")
    tree, cache = copy_tree(tmp_path / "tree"), tmp_path / "cache"
    first = probe(tree, cache)
    if not first["compiled"]:
        pytest.skip("the kernels run uncompiled (LPV_MPC_KERNELS=numpy or numba unusable)")
    assert first["rk4_file"].startswith(str(tree)) and first["rk4_servo_file"].startswith(str(tree))
    assert pathlib.Path(first["cache_dir"]).parent == cache
    again = probe(tree, cache)  # the disk cache is in use: what could go stale
    assert again["rk4"] == first["rk4"] and again["rk4_servo"] == first["rk4_servo"]
    assert again["rk4_cache_hits"] > 0 and again["rk4_servo_cache_hits"] > 0, again

    model_py = tree / "av_foundation" / "model.py"
    text = model_py.read_text()
    assert text.count(EDIT[0]) == 1, "the edit of model.body no longer applies"
    model_py.write_text(text.replace(*EDIT))
    edited = probe(tree, cache)
    cold = probe(tree, tmp_path / "empty_cache")
    assert edited["cache_dir"] != first["cache_dir"]
    for user in ("rk4", "rk4_servo"):
        assert edited[user] != first[user], f"{user} still runs the old model"
        assert edited[user] == cold[user], f"{user}: the cached run differs from a cold compile"
        assert edited[user + "_cache_hits"] == 0, f"{user} was loaded from a cache compiled before the edit"
