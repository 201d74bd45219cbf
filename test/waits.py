"""How long the tests wait for something to happen (no tests here).

A wait returns as soon as its condition holds, so a generous limit costs nothing when things
work; it only decides how long a failure takes to be reported. The limits written in the tests
are what an idle machine needs; :func:`patient` multiplies them by ``LPV_MPC_TEST_WAIT_SCALE``
(default 4), so that the suite passes on a machine busy with other jobs (DDS discovery, a node's
start-up and its first numba compile all stretch with the load).
"""
import os

ENV = "LPV_MPC_TEST_WAIT_SCALE"


def scale() -> float:
    raw = os.environ.get(ENV, "").strip()
    try:
        value = float(raw) if raw else 4.0
    except ValueError:
        raise ValueError(f"{ENV}={raw!r}: expected a number >= 1") from None
    if not value >= 1.0:
        raise ValueError(f"{ENV}={raw!r}: expected a number >= 1")
    return value


def patient(timeout: float) -> float:
    """The wait limit for ``timeout`` seconds of an idle machine."""
    return float(timeout) * scale()
