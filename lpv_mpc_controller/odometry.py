"""What the controller makes of the twist of nav_msgs/Odometry (docs/paths.md). No ROS imports.

The MPC's state is [Vx, Vy, psi, psidot, X, Y]; the dynamic bicycle model needs the lateral speed
Vy and the yaw rate psidot. Kinematic odometry (wheel odometry, many localisation stacks) reports
Vy = 0, and some sources no yaw rate (0): fed to the MPC as they are, a zero yaw rate in a bend
makes it steer ever harder (measured: 20 m off a figure-eight). :class:`TwistCompletion` fills them
in, per the controller parameter ``odometry_twist``:

- ``measured``: Vy and psidot used as received;
- ``estimated``: always estimated: psidot from the heading change since the previous state,
  wrap(psi_k - psi_{k-1}) / (t_k - t_{k-1}); Vy from the MPC's own prediction of this state
  (the previous step's predicted trajectory at this stamp: the model driven by the applied
  commands, corrected every step by the measured Vx, heading and position);
- ``auto`` (default): a field received as exactly 0.0 is replaced by its estimate when the
  estimate is larger than ``ZERO_THRESHOLD`` in magnitude; any other value is used as received
  (a dynamic state estimator's values, and the plant simulation's, are never touched while the
  vehicle turns, so lock-step and offline results stay exactly as they were).

No estimate exists for the first state, after a gap of more than ``MAX_GAP_S`` between states,
or (Vy) before the MPC's first prediction: the received values are used then.
"""
from __future__ import annotations

import math

import numpy as np

TWIST_MODES = ("auto", "measured", "estimated")
ZERO_THRESHOLD = 1e-3   # [m/s, rad/s]: smaller estimates leave an exact zero alone
MAX_GAP_S = 0.5         # states further apart give no estimate


class TwistCompletion:
    def __init__(self, mode: str, ts: float):
        if mode not in TWIST_MODES:
            raise ValueError(f"odometry_twist {mode!r} is not one of {', '.join(TWIST_MODES)}")
        self.mode = mode
        self.ts = float(ts)
        self.prev = None          # (t_ns, psi) of the previous state
        self.filled = {"vy": 0, "yaw_rate": 0}

    def reset(self) -> None:
        """Forget the previous state (no estimate for the next one)."""
        self.prev = None

    def complete(self, t_ns: int, x: np.ndarray, pred_t_ns: int | None, x_pred: np.ndarray | None) -> np.ndarray:
        """x (a copy when changed) with Vy and psidot completed; ``x_pred`` (N+1, 6) is the MPC's
        last predicted trajectory, starting at ``pred_t_ns``."""
        prev, self.prev = self.prev, (int(t_ns), float(x[2]))
        if self.mode == "measured" or prev is None:
            return x
        dt = (int(t_ns) - prev[0]) / 1e9
        if not 0.0 < dt <= MAX_GAP_S:
            return x
        out = x
        force = self.mode == "estimated"
        r = math.remainder(float(x[2]) - prev[1], 2.0 * math.pi) / dt
        if force or (x[3] == 0.0 and abs(r) > ZERO_THRESHOLD):
            out = out.copy()
            out[3] = r
            self.filled["yaw_rate"] += 1
        if x_pred is not None and pred_t_ns is not None and (force or x[1] == 0.0):
            k = (int(t_ns) - int(pred_t_ns)) / 1e9 / self.ts
            if 0.0 <= k <= x_pred.shape[0] - 1:
                vy = float(np.interp(k, np.arange(x_pred.shape[0]), x_pred[:, 1]))
                if force or abs(vy) > ZERO_THRESHOLD:
                    out = out.copy() if out is x else out
                    out[1] = vy
                    self.filled["vy"] += 1
        return out
