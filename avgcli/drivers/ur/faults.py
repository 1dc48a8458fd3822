"""Fault injection for the ``ur`` twin: ``--driver-opt fault=KIND:N`` on the N-th motion command.

Kinds:
    protective_stop: the arm twin enters a protective stop halfway through the N-th move
        (the driver halts, raises DriverError; the run ends safely).
    disconnect: the arm twin raises ``RuntimeError`` halfway through the N-th move, as
        ur-rtde does on a lost connection.
    grasp: the hand twin's next close after the N-th move closes on nothing.

Several faults: ``fault=protective_stop:3,grasp:1``. Motion commands are counted from 1 over
the driver's lifetime (each joint move the arm is sent counts once).
"""

from __future__ import annotations

from dataclasses import dataclass, field

KINDS = ("protective_stop", "disconnect", "grasp")


def parse_faults(text: str) -> dict[int, str]:
    """``"protective_stop:3,grasp:1"`` -> ``{3: "protective_stop", 1: "grasp"}``.

    Raises:
        ValueError: naming the bad entry.
    """
    out: dict[int, str] = {}
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        kind, sep, n = part.partition(":")
        if kind not in KINDS or not sep or not n.strip().isdigit() or int(n) < 1:
            raise ValueError(
                f"fault={part!r}: write KIND:N with KIND one of {', '.join(KINDS)} and N >= 1 "
                "(e.g. fault=protective_stop:3)"
            )
        out[int(n)] = kind
    return out


@dataclass
class FaultPlan:
    """Which motion command fails how; shared by the arm and hand twins."""

    at: dict[int, str] = field(default_factory=dict)
    motions: int = 0
    grasp_pending: bool = False

    def on_motion(self) -> str | None:
        """Count one motion command; the arm fault to inject now, if any."""
        self.motions += 1
        kind = self.at.get(self.motions)
        if kind == "grasp":
            self.grasp_pending = True
            return None
        return kind

    def take_grasp_fault(self) -> bool:
        """Whether the hand's close now must fail (once)."""
        if self.grasp_pending:
            self.grasp_pending = False
            return True
        return False
