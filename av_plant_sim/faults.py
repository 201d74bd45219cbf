"""The real-time plant's faults of the stack around it (``mode:=realtime``; lock-step waits for
each command and is unaffected): the command watchdog and starvation.

- **Command watchdog** (``command_timeout`` > 0): when no command arrived for ``command_timeout``
  seconds of the node clock, the plant stops the vehicle under control: the steering is held at
  its last command and the acceleration makes Vx fall at ``watchdog_deceleration`` on a straight
  line (the rolling resistance mu g is compensated). Vx never goes below
  ``vx_min_domain + WATCHDOG_VX_MARGIN``: there it is clamped and the state is held (the model is
  singular at Vx = 0; the vehicle never drives backwards). The next command ends it: it is
  applied at once.
- **Starvation** (``max_gap`` > 0): the plant integrates a wall gap in substeps of at most the
  nominal period (1 / ``integration_rate``); a gap longer than ``max_gap`` (the process got no
  CPU: machine overloaded) is not integrated. The run's clock pauses: the state is held across
  the gap, the gap does not count toward ``duration`` nor toward the command silence, and the
  run is reported as starved, never as a vehicle failure (only the plant's clock pauses: the
  reference and the controller keep the node clock).

Both go to /diagnostics (status ``<node>: plant``: WARN while the watchdog holds or just after a
starvation, OK otherwise, at about 1 Hz and at once on a change) and to the trajectory CSV's
``# key: value`` lines (:meth:`Faults.info`), which :mod:`lpv_mpc_av.run_outcome` reads.
"""
from __future__ import annotations

from av_foundation.msg_math import NS_PER_S

OK, WARN = 0, 1
WATCHDOG_VX_MARGIN = 0.05     # [m/s] above vx_min_domain: where the watchdog's stop is clamped
STATUS_PERIOD_NS = NS_PER_S   # the periodic /diagnostics status
STARVED_WARN_NS = 5 * NS_PER_S  # the status stays WARN this long after a starvation


class Faults:
    """The watchdog's and the starvation's state and figures; the real-time policy asks
    :meth:`input` for the command of each substep and :meth:`starved` before a gap."""

    def __init__(self, command_timeout: float, deceleration: float, max_gap: float, vx_floor: float, mug: float):
        self.timeout_ns = int(round(command_timeout * NS_PER_S))
        self.decel = float(deceleration)
        self.max_gap_ns = int(round(max_gap * NS_PER_S))
        self.vx_floor = float(vx_floor)
        self.mug = float(mug)           # rolling resistance: the command that keeps Vx on a straight line
        self.last_cmd_ns = None         # node clock of the latest command's arrival
        self.active_since = None        # node clock at which the watchdog took over (None: off)
        self.fires = 0
        self.watchdog_ns = 0            # total time under the watchdog (closed periods)
        self.starvations = 0
        self.starved_ns = 0
        self.starved_max_ns = 0
        self.last_starved_ns = None     # node clock at the end of the latest starvation
        self.changed = False            # a status is due at once

    # -------------------------------------------------------------- commands
    def command(self, now_ns: int) -> float | None:
        """A command arrived at ``now_ns``; the watchdog's duration when it ends one, else None."""
        self.last_cmd_ns = now_ns
        if self.active_since is None:
            return None
        gap = now_ns - self.active_since
        self.watchdog_ns += gap
        self.active_since = None
        self.changed = True
        return gap / NS_PER_S

    def input(self, t_ns: int, u_hold, vx: float, h: float):
        """The command for the substep [t_ns, t_ns + h], or None to hold the state (clamped)."""
        if not self.timeout_ns or self.last_cmd_ns is None or t_ns - self.last_cmd_ns < self.timeout_ns:
            return u_hold
        if self.active_since is None:
            self.active_since = t_ns
            self.fires += 1
            self.changed = True
        if vx <= self.vx_floor + 1e-9:
            return None
        dv = max(-self.decel * h, self.vx_floor - vx)  # the last substep lands on the floor
        return (u_hold[0], self.mug + dv / h)

    # -------------------------------------------------------------- starvation
    def starved(self, gap_ns: int, now_ns: int) -> bool:
        """A wall gap of ``gap_ns`` before ``now_ns``: True when it is a starvation (not integrated)."""
        if not self.max_gap_ns or gap_ns <= self.max_gap_ns:
            return False
        self.starvations += 1
        self.starved_ns += gap_ns
        self.starved_max_ns = max(self.starved_max_ns, gap_ns)
        self.last_starved_ns = now_ns
        if self.last_cmd_ns is not None:  # the silence of a stopped plant is not the controller's
            self.last_cmd_ns = min(self.last_cmd_ns + gap_ns, now_ns)
        if self.active_since is not None:
            self.active_since = min(self.active_since + gap_ns, now_ns)
        self.changed = True
        return True

    # -------------------------------------------------------------- reports
    def status(self, now_ns: int) -> tuple[int, str]:
        if self.active_since is not None:
            silent = (now_ns - self.last_cmd_ns) / NS_PER_S
            return WARN, (f"command watchdog: no command for {silent:.2f} s (command_timeout "
                          f"{self.timeout_ns / NS_PER_S:g} s): stopping at {self.decel:g} m/s^2, steering held")
        if self.last_starved_ns is not None and now_ns - self.last_starved_ns < STARVED_WARN_NS:
            return WARN, (f"plant starved for {self.starved_max_ns / NS_PER_S:.2f} s (machine overloaded): the "
                          f"run's clock paused, the state held ({self.starvations} so far)")
        return OK, "running"

    def values(self, now_ns: int) -> dict:
        return {"watchdog_active": self.active_since is not None, "watchdog_fires": self.fires,
                "watchdog_s": self.total_watchdog_s(now_ns), "starvations": self.starvations,
                "starved_s": self.starved_ns / NS_PER_S, "command_timeout_s": self.timeout_ns / NS_PER_S,
                "max_gap_s": self.max_gap_ns / NS_PER_S}

    def total_watchdog_s(self, now_ns: int | None) -> float:
        open_ns = now_ns - self.active_since if self.active_since is not None and now_ns is not None else 0
        return (self.watchdog_ns + max(0, open_ns)) / NS_PER_S

    def info(self, now_ns: int | None) -> dict:
        """The trajectory CSV's lines (:mod:`lpv_mpc_av.run_outcome` reads them)."""
        return {"watchdog_fires": self.fires, "watchdog_s": self.total_watchdog_s(now_ns),
                "starvations": self.starvations, "starved_s": self.starved_ns / NS_PER_S,
                "starved_max_s": self.starved_max_ns / NS_PER_S}

    def summary(self, now_ns: int | None) -> str:
        out = ""
        if self.fires:
            out += f", command watchdog fired {self.fires}x for {self.total_watchdog_s(now_ns):.2f} s"
        if self.starvations:
            out += (f", plant starved {self.starvations}x for {self.starved_ns / NS_PER_S:.2f} s (machine "
                    "overloaded; the run's clock paused)")
        return out
