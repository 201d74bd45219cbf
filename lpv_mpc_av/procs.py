"""Start, watch and stop the package's processes (nodes, recorder) with bounded lifetimes.

Used by ``lpv-mpc run``, the demo, benchmarks and integration tests. Every process gets a
hard timeout, the loopback DDS profile and an explicit ROS domain; processes are ended by PID
(SIGINT first, then SIGTERM, then SIGKILL).
"""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]


# The variable Fast DDS reads its XML profile from: Fast DDS 3 (ROS 2 Kilted and later) reads
# FASTDDS_DEFAULT_PROFILES_FILE and logs a deprecation warning when the old name is also set;
# Fast DDS 2 (Humble, Iron, Jazzy) reads only FASTRTPS_DEFAULT_PROFILES_FILE: with only the new name
# set, a Jazzy node ignores the loopback profile and binds 0.0.0.0 and the external interfaces.
FASTDDS_VAR = "FASTDDS_DEFAULT_PROFILES_FILE"
FASTRTPS_VAR = "FASTRTPS_DEFAULT_PROFILES_FILE"
FAST_DDS_2_DISTROS = ("foxy", "galactic", "humble", "iron", "jazzy")
FAST_DDS_3_DISTROS = ("kilted", "lyrical", "rolling")
# rclpy's major version per distribution (rosdistro */distribution.yaml), for pip-wheel venvs,
# which set no ROS_DISTRO: the first prefix with rclpy in its ament index tells the distribution.
RCLPY_MAJOR_DISTRO = {3: "humble", 4: "iron", 7: "jazzy", 9: "kilted", 10: "lyrical"}


def ros_prefixes(environ=None) -> list[pathlib.Path]:
    """Install prefixes in search order: AMENT_PREFIX_PATH (a sourced ROS install or colcon
    workspace), then this interpreter's prefix (a venv with the ROS wheels)."""
    environ = os.environ if environ is None else environ
    out = []
    for p in [*environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]:
        if p and pathlib.Path(p) not in out:
            out.append(pathlib.Path(p))
    return out


def fastdds_majors(environ=None) -> set[int]:
    """Fast DDS major versions that may be in use (2, 3; empty when nothing tells)."""
    environ = os.environ if environ is None else environ
    found = set()
    for prefix in ros_prefixes(environ):
        # the CMake packages of Fast DDS: share/fastrtps (2.x) and share/fastdds (3.x)
        if (prefix / "share" / "fastdds").is_dir():
            found.add(3)
        if (prefix / "share" / "fastrtps").is_dir():
            found.add(2)
    distro = environ.get("ROS_DISTRO", "").strip().lower()
    if distro in FAST_DDS_2_DISTROS:
        found.add(2)
    elif distro in FAST_DDS_3_DISTROS:
        found.add(3)
    return found


def profile_variables(environ=None) -> tuple[str, ...]:
    """The variables to set for a Fast DDS profile: FASTDDS_DEFAULT_PROFILES_FILE always (Fast
    DDS 2 ignores it), FASTRTPS_DEFAULT_PROFILES_FILE unless only Fast DDS 3 is in use (when
    Fast DDS 2 may be in use, or it cannot be told, both)."""
    if fastdds_majors(environ) == {3}:
        return (FASTDDS_VAR,)
    return (FASTDDS_VAR, FASTRTPS_VAR)


def ros_distro(environ=None) -> str | None:
    """The ROS 2 distribution in use: ROS_DISTRO (set by a ROS install's setup script), else
    from the version of the rclpy the ament index finds (the PyPI wheels set no ROS_DISTRO)."""
    environ = os.environ if environ is None else environ
    distro = environ.get("ROS_DISTRO", "").strip().lower()
    if distro:
        return distro
    import re
    for prefix in ros_prefixes(environ):
        share = prefix / "share"
        if not (share / "ament_index" / "resource_index" / "packages" / "rclpy").is_file():
            continue
        try:
            m = re.search(r"<version>\s*(\d+)\.", (share / "rclpy" / "package.xml").read_text())
        except OSError:
            continue
        return RCLPY_MAJOR_DISTRO.get(int(m.group(1))) if m else None
    return None


def default_profile() -> pathlib.Path:
    """The loopback-only Fast DDS profile: from the source tree or an installed share/ (a colcon
    install's through the ament index; see params.config_dirs)."""
    from av_foundation.params import config_path
    return config_path("fastdds_loopback.xml")


def dds_profile_env(env: dict, profile=None, *, default: bool = True) -> dict:
    """Point the Fast DDS in use at a profile, in ``env`` (modified and returned).

    ``profile`` given: that file, under every variable of :func:`profile_variables`. Otherwise a
    profile the caller already set is kept and copied to the variable the Fast DDS in use reads
    (a Jazzy user who set only FASTDDS_DEFAULT_PROFILES_FILE gets it read); with none set, the
    package's loopback profile (``default=False``: leave DDS alone). The old variable is dropped
    where only Fast DDS 3 is in use and it names the same file (no deprecation warning)."""
    names = profile_variables(env)
    if profile is None:
        # the name the Fast DDS in use reads first, then the other one
        order = (FASTRTPS_VAR, FASTDDS_VAR) if FASTRTPS_VAR in names else (FASTDDS_VAR, FASTRTPS_VAR)
        chosen = next((env[v] for v in order if env.get(v)), None)
        if chosen is None:
            if not default:
                return env
            chosen = str(default_profile())
        for v in names:
            if not env.get(v):
                env[v] = chosen
    else:
        chosen = str(profile)
        for v in names:
            env[v] = chosen
    if FASTRTPS_VAR not in names and (profile is not None or env.get(FASTRTPS_VAR) == env.get(FASTDDS_VAR)):
        env.pop(FASTRTPS_VAR, None)
    return env


def ros_env(domain_id: int | None = None, extra: dict | None = None) -> dict:
    """Environment for a child ROS process: loopback DDS profile (unless the caller set one),
    a ROS domain, no buffering."""
    env = dict(os.environ)
    dds_profile_env(env)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("ROS_DOMAIN_ID", "42")
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    if extra:
        env.update({k: str(v) for k, v in extra.items()})
    return env


def run_node_module(module: str) -> None:
    """Entry of the pip-install launchers (scripts/*): make the Fast DDS in use read the
    profile the caller set (never imposes one), then run ``module`` as ``__main__``."""
    import runpy
    dds_profile_env(os.environ, default=False)
    runpy.run_module(module, run_name="__main__", alter_sys=True)


@dataclass
class ManagedProcess:
    """A child process with a name, a log file and a deadline."""
    name: str
    popen: subprocess.Popen
    log_path: pathlib.Path | None
    deadline: float
    _log_file: object = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self):
        rc = self.popen.poll()
        if rc is None and time.monotonic() > self.deadline:
            self.stop()
            return self.popen.returncode
        return rc

    def stop(self, grace_s: float = 5.0) -> int:
        """End the process by PID: SIGINT, then SIGTERM, then SIGKILL. Returns its exit code."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if self.popen.poll() is not None:
                break
            try:
                os.kill(self.popen.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        if self.popen.poll() is None:
            self.popen.wait(timeout=5)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return self.popen.returncode

    def wait(self, timeout: float | None = None) -> int:
        limit = self.deadline - time.monotonic()
        if timeout is not None:
            limit = min(limit, timeout)
        try:
            return self.popen.wait(timeout=max(0.0, limit))
        except subprocess.TimeoutExpired:
            return self.stop()

    def log_text(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def json_lines(self) -> list[dict]:
        """The JSON objects the process printed, one per line (other lines are skipped)."""
        import json
        out = []
        for line in self.log_text().splitlines():
            line = line.strip()
            if line.startswith("{"):
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
        return out


def python_module_cmd(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *map(str, args)]


_STARTED: list[tuple[int, ManagedProcess]] = []  # (serial, process) of the processes still running
_SERIAL = [0]


def started_count() -> int:
    """How many processes :func:`start` has started in this interpreter (a mark for running_since)."""
    return _SERIAL[0]


def running_since(mark: int) -> list[ManagedProcess]:
    """The processes :func:`start` started after ``mark`` (a :func:`started_count`) that are still
    running: what a caller (a test, a benchmark) forgot to stop."""
    _STARTED[:] = [(k, p) for k, p in _STARTED if p.popen.poll() is None]  # forget the ended ones
    return [p for k, p in _STARTED if k >= mark]


def start(name: str, cmd: list[str], *, env: dict | None = None, log_dir: pathlib.Path | None = None,
          timeout_s: float = 600.0, cwd: str | None = None) -> ManagedProcess:
    """Start ``cmd`` with a hard deadline; stdout and stderr go to ``log_dir/name.log``."""
    log_path = None
    log_file = subprocess.DEVNULL
    if log_dir is not None:
        log_dir = pathlib.Path(log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        log_path = log_dir / f"{name}.log"
        log_file = open(log_path, "w")
    popen = subprocess.Popen(cmd, env=env if env is not None else ros_env(), stdout=log_file,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=cwd)
    proc = ManagedProcess(name=name, popen=popen, log_path=log_path, deadline=time.monotonic() + timeout_s,
                          _log_file=log_file if log_dir is not None else None)
    running_since(0)  # the list holds running processes only
    _STARTED.append((_SERIAL[0], proc))
    _SERIAL[0] += 1
    return proc


def stop_all(procs, grace_s: float = 5.0) -> dict[str, int]:
    """Stop several processes (in reverse start order); returns name -> exit code."""
    codes = {}
    for p in reversed(list(procs)):
        codes[p.name] = p.stop(grace_s=grace_s)
    return codes


def udp_sockets_outside_loopback(pids) -> list[str]:
    """Lines of `ss -uanp` for the given PIDs whose local address is not loopback."""
    pids = {int(p) for p in pids}
    out = subprocess.run(["ss", "-uanp"], capture_output=True, text=True, timeout=10).stdout
    bad = []
    for line in out.splitlines()[1:]:
        parts = line.split()
        if len(parts) < 5:
            continue
        local = parts[3]
        owners = {int(tok.split("=")[1].rstrip(",)")) for tok in line.split() if "pid=" in tok
                  for tok in tok.split(",") if tok.startswith("pid=")}
        if owners & pids and not (local.startswith("127.") or local.startswith("[::1]")):
            bad.append(line)
    return bad
