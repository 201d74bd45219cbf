"""The plant node's trajectory CSV (parameter ``trajectory_csv``): writing it, reading it back.

A header line ``t_ns,Vx,Vy,psi,psidot,X,Y,delta,a``, one row per state (node-clock stamp in
nanoseconds, the six states and the input applied from it, as exact decimal floats; the last
state's input is ``nan, nan`` in lock-step), then ``# key: value`` lines (origin_ns, loop_wall_s,
hold_wall_s, resends, mode, ...) and an ``# aborted: ...`` line when the run stopped early.
"""
from __future__ import annotations

import pathlib

CSV_HEADER = "t_ns,Vx,Vy,psi,psidot,X,Y,delta,a"


def format_row(t_ns: int, x, u) -> str:
    return ",".join([str(int(t_ns))] + [repr(float(v)) for v in x] + [repr(float(v)) for v in u])


def write_trajectory(path, rows, aborted: str = "", info: dict | None = None) -> None:
    """rows: (t_ns, x (6,), u (2,)); the last state has u = (nan, nan). ``info`` and ``aborted``
    become ``# key: value`` lines at the end."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        f.write(CSV_HEADER + "\n")
        for t_ns, x, u in rows:
            f.write(format_row(t_ns, x, u) + "\n")
        for k, val in (info or {}).items():
            f.write(f"# {k}: {val}\n")
        if aborted:
            f.write(f"# aborted: {aborted}\n")
    tmp.replace(path)


def trajectory_info(path) -> dict:
    """The ``# key: value`` lines of a trajectory CSV (origin_ns, aborted, loop_wall_s, hold_wall_s,
    resends, mode, ...), as strings."""
    out = {}
    for line in pathlib.Path(path).read_text().splitlines():
        if line.startswith("# ") and ":" in line:
            k, val = line[2:].split(":", 1)
            out[k.strip()] = val.strip()
    return out


def read_trajectory(path):
    """(t_ns int64 (N,), states (N, 6), inputs (N-1, 2), aborted str) of a trajectory CSV.
    Stamps are on the node clock: subtract the ``origin_ns`` of :func:`trajectory_info` (or the
    first stamp) for times relative to the run's start."""
    import numpy as np
    t, xs, us, aborted = [], [], [], ""
    for line in pathlib.Path(path).read_text().splitlines()[1:]:
        if line.startswith("# aborted:"):
            aborted = line.split(":", 1)[1].strip()
            continue
        if not line or line.startswith("#"):
            continue
        parts = line.split(",")
        t.append(int(parts[0]))
        xs.append([float(v) for v in parts[1:7]])
        us.append([float(v) for v in parts[7:9]])
    return (np.array(t, dtype=np.int64), np.array(xs, dtype=float).reshape(-1, 6),
            np.array(us[:-1], dtype=float).reshape(-1, 2), aborted)
