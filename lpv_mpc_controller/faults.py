"""Fault injection for the tests of the controller node's exception handling.

``ControllerNode(..., faults=FaultInjector("step@3,path@2"))`` makes the 3rd control step and the
2nd path decoding raise :class:`InjectedFault` (``step@*``: every one). The node calls
:meth:`FaultInjector.maybe_raise` on its real code paths; the default injector (no spec) does
nothing. No ROS imports.
"""
from __future__ import annotations


class InjectedFault(RuntimeError):
    """Raised by :class:`FaultInjector`."""


class FaultInjector:
    """``spec``: comma-separated ``where@k`` (the k-th call at ``where`` raises) or ``where@*``
    (every call raises); empty: no fault."""

    def __init__(self, spec: str = ""):
        self.spec = spec
        self.at: dict[str, set | str] = {}
        self.calls: dict[str, int] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            where, _, k = part.partition("@")
            if k == "*":
                self.at[where] = "*"
            else:
                ks = self.at.setdefault(where, set())
                if isinstance(ks, set):
                    ks.add(int(k))

    def __bool__(self) -> bool:
        return bool(self.at)

    def maybe_raise(self, where: str) -> None:
        if not self.at:
            return
        k = self.calls[where] = self.calls.get(where, 0) + 1
        ks = self.at.get(where)
        if ks == "*" or (isinstance(ks, set) and k in ks):
            raise InjectedFault(f"injected fault in {where} #{k} (faults={self.spec!r})")
