"""The interface between the plant node (:mod:`av_plant_sim.node`) and its timing policy, one per
``mode``: :class:`av_plant_sim.lockstep.Lockstep` (simulated time, one control period per
command) and :class:`av_plant_sim.realtime.Realtime` (the node clock).

The node holds the parameters, the publishers and the run's record (``rows``, ``origin_ns``,
``started``, ``aborted``, ``exit_code``) and converts messages; a policy decides when the vehicle
is integrated and when a state goes out. The policy calls back into the node through
``publish_state(t_ns)``, ``publish_clock(t_ns)``, ``start(origin_ns)`` (the shared start),
``log_waiting(what)``, ``check_divergence(t_rel)`` and ``finish()`` (the end of the run).
"""
from __future__ import annotations


class TimingPolicy:
    """What the plant node calls; a policy builds its timers in its constructor
    ``(node, values, start_time_ns)`` (the declared parameter values) and may refuse the
    configuration there with a ConfigError."""

    MODE = ""
    SIM_TIME_REASON = ""  # why use_sim_time cannot change while the plant runs
    resends = 0           # states sent again because their command did not come

    def on_command(self, t_ns: int, u) -> None:
        """A well-formed command (stamp, (delta, a)) arrived while the run is on."""
        raise NotImplementedError

    def end(self) -> tuple[int, tuple | None]:
        """At the end of the run: (the stamp of the last state, the trajectory row to append
        for it or None when the trajectory has it already)."""
        raise NotImplementedError

    def interrupted_row(self) -> tuple | None:
        """The row that completes the trajectory when a signal ends the run early."""
        return None

    def summary(self, sim_s: float, wall_s: float) -> str:
        """Extra figures for the end-of-run log line (after the wall time)."""
        return ""

    def info(self) -> dict:
        """Extra ``# key: value`` lines of the trajectory CSV (before the common ones)."""
        return {}
