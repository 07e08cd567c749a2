"""The control lease: one operator commands at a time (docs/protocol.md "Control lease").

The first operator to command (or to ask) takes the lease; anyone else is
refused with the holder's name; every accepted command renews it; a holder
silent for ``timeout_s`` loses it; ``release`` gives it up. Times are the
monotonic arrival times of the commands. Pure logic, no clock of its own.
"""

from __future__ import annotations

from dataclasses import dataclass


class LeaseHeldError(Exception):
    """Another operator holds control; the text names them."""


@dataclass
class ControlLease:
    timeout_s: float
    holder: str | None = None
    heard_s: float = 0.0  # arrival time of the holder's last accepted command

    def claim(self, operator: str, at_s: float) -> None:
        """``operator`` commands at ``at_s``: take or renew the lease, or LeaseHeldError."""
        if self.holder is not None and self.holder != operator:
            raise LeaseHeldError(f"control is held by {self.holder!r}; you ({operator!r}) can watch")
        renewing = self.holder == operator
        self.holder = operator
        self.heard_s = max(self.heard_s, at_s) if renewing else at_s

    def release(self, operator: str) -> bool:
        """Give the lease up; False when ``operator`` did not hold it (nothing changes)."""
        if self.holder != operator:
            return False
        self.holder = None
        return True

    def lapse(self, now_s: float) -> str | None:
        """Drop a holder silent for longer than the timeout; returns who lost it, or None."""
        if self.holder is not None and now_s - self.heard_s > self.timeout_s:
            lost, self.holder = self.holder, None
            return lost
        return None
