"""`python -m lpv_mpc_av.tools.warm_cache` (run by make when it builds a venv) compiles every kernel
of the package into the kernel cache, so a node's first command does not wait for numba."""
import os
import pathlib
import re
import subprocess
import sys

import pytest

from av_foundation import compiled

ROOT = pathlib.Path(__file__).resolve().parent.parent
JITTED = re.compile(r"^@(?:\w+\.)?_?jit\b[^\n]*\n(?:@[^\n]*\n)*def (\w+)|^(\w+)\s*=\s*(?:\w+\.)?_?jit\(", re.M)


@pytest.mark.skipif(not compiled.COMPILED, reason="numba is not in use: nothing is compiled")
def test_warm_cache_compiles_a_kernel_of_every_kernel_file(tmp_path):
    env = dict(os.environ, LPV_MPC_CACHE_DIR=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, "-m", "lpv_mpc_av.tools.warm_cache"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "closed loops compiled into" in r.stdout
    indexed = {p.name.split(".")[0] for p in (tmp_path / "cache").rglob("*.nbi")}
    kernel_files = {p.stem for p in compiled.kernel_sources() if JITTED.search(p.read_text())}
    assert kernel_files and kernel_files <= indexed, f"not compiled by warm_cache: {sorted(kernel_files - indexed)}"
