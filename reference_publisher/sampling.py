"""A reference sampled into time-stamped waypoints, as the reference node streams it.

The offline closed loop (:mod:`lpv_mpc_av.sim`) and the reference node both call
:func:`sample_waypoints`, so both worlds give the controller the same numbers.
"""
from __future__ import annotations

import numpy as np

from av_foundation.msg_math import NS_PER_S, wire_yaw_array
from av_foundation.waypoints import Waypoints


def sample_waypoints(reference, t0_ns: int, count: int, spacing_ns: int) -> Waypoints:
    """``count`` waypoints of ``reference`` stamped t0, t0 + spacing, ... (ns)."""
    t_ns = np.int64(t0_ns) + np.arange(count, dtype=np.int64) * np.int64(spacing_ns)
    s = reference.sample(t_ns / NS_PER_S)
    return Waypoints(t_ns=t_ns, x=np.asarray(s.x, dtype=float), y=np.asarray(s.y, dtype=float),
                     yaw=wire_yaw_array(s.psi))

