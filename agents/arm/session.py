"""The run loop: heard command -> plan -> checks -> the arm, one command after another.

:func:`run_session` takes any iterable of :class:`~agents.arm.heard.Heard` (typed
sentences, decoded clips, a live front end) and, for each:

1. nothing understood (no command): reported, nothing moves, the loop goes on;
2. not reliable: announced; carried out only if ``confirm(heard)`` says so (the
   command line asks on an interactive terminal and never otherwise);
3. refused if the cell is no longer as the calibration says (:class:`CellState`);
4. planned in the simulated cell (:class:`~agents.arm.plan.Planner`; a plan that
   fails there is refused) and checked (:func:`~agents.arm.safety.check_plan`; any
   violation refuses the whole plan);
5. carried out by the arm (``arm.execute(plan)``), or, with no arm (a dry run), not;
   an arm that can judge the outcome (the simulated one) reports ``failed`` when the
   task's check says it did not succeed.

Each command gives one record (``emit``): what was heard, the outcome, the plan, the
checks and what was executed. An :class:`~agents.arm.xarm.ArmFault` (the arm was
stopped) is recorded and re-raised: the run ends there.

:class:`CellState` keeps what carried-out commands changed, since the cell has no
perception: an object that was picked up, put away or turned is no longer where
the calibration says, so commands naming it are refused, except ``place`` of the
object the gripper holds; while the gripper holds something only that ``place`` is
taken; ``place`` needs the object in the gripper (``pick`` it up first). A dry run
keeps the same account, as if each plan had run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

from navir_avsr.lang.grammar import Command

from .heard import Heard
from .plan import PlanError, Planner
from .safety import check_plan
from .xarm import ArmFault

__all__ = ["Executor", "CellState", "Outcome", "SessionSummary", "run_session"]


class Executor(Protocol):
    """What carries a checked plan out: :class:`~agents.arm.simarm.SimArm`, :class:`~agents.arm.xarm.XArmDriver`."""

    def execute(self, plan: Any) -> dict[str, Any]: ...


class Outcome:
    """The outcome names a record carries."""

    EXECUTED = "executed"
    FAILED = "failed"  # carried out in the simulated cell, where the task's check says it did not succeed
    PLANNED = "planned"  # a dry run: planned and checked, not carried out
    NOT_UNDERSTOOD = "not understood"
    UNRELIABLE = "unreliable"
    REFUSED = "refused"
    ARM_STOPPED = "arm stopped"


@dataclass
class CellState:
    """What the commands carried out so far changed in the cell (module docstring)."""

    holding: str | None = None
    changed: dict[str, str] = field(default_factory=dict)

    def refusal(self, c: Command) -> str:
        """Why ``c`` cannot be carried out in the cell as it now is; empty when it can."""
        if self.holding is not None:
            if c.verb == "place" and c.object == self.holding:
                return ""
            return (f"the gripper holds the {_name(self.holding)} ({self.changed[self.holding]}); put it in the box "
                    f"or the bin first")
        if c.object is not None and c.object in self.changed:
            return (f"the {_name(c.object)} is no longer where the calibration says ({self.changed[c.object]}); put "
                    f"it back and start a new run")
        if c.verb == "place":
            return f"'place' needs the {_name(c.object)} in the gripper: pick it up first"
        return ""

    def after(self, c: Command, index: int) -> None:
        """Account for ``c`` (command ``index`` of the run) having been carried out."""
        if c.verb == "pick":
            self.holding = c.object
            self.changed[c.object] = f"picked up by command {index}"
        elif c.verb in ("move", "place"):
            self.holding = None
            self.changed[c.object] = f"put in the {c.location} by command {index}"
        elif c.verb == "rotate":
            self.changed[c.object] = f"turned by command {index}"


def _name(symbol: str | None) -> str:
    return (symbol or "").replace("_", " ")


@dataclass
class SessionSummary:
    """How the commands of a run ended: a count per :class:`Outcome` name."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, outcome: str) -> None:
        self.counts[outcome] = self.counts.get(outcome, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    @property
    def all_done(self) -> bool:
        """Every command was carried out (or, in a dry run, planned and passed its checks)."""
        return self.total == self.counts.get(Outcome.EXECUTED, 0) + self.counts.get(Outcome.PLANNED, 0)


def run_session(heard: Iterable[Heard], planner: Planner, arm: Executor | None, *,
                confirm: Callable[[Heard], bool] = lambda h: False, emit: Callable[[dict[str, Any]], None],
                log: Callable[[str], None] = lambda line: None, state: CellState | None = None) -> SessionSummary:
    """Carry out every heard command (module docstring).

    Args:
        heard: the commands, in order.
        planner: plans in the calibrated simulated cell.
        arm: carries plans out; None for a dry run.
        confirm: asked about each unreliable decode; True carries it out.
        emit: called with each command's record.
        log: human-readable progress (the plan's lines, what is done).
        state: the cell's account (a fresh one by default).

    Raises:
        ArmFault: the arm was stopped (after its record is emitted).
    """
    cal = planner.calibration
    state = state if state is not None else CellState()
    summary = SessionSummary()
    for index, h in enumerate(heard):
        record: dict[str, Any] = {"index": index, "heard": h.to_dict(), "calibration": cal.name,
                                  "arm": "dry run" if arm is None else type(arm).__name__}

        def done(outcome: str, reason: str = "") -> None:
            record.update(outcome=outcome, reason=reason)
            summary.add(outcome)
            log(f"[{index}] {outcome}{': ' + reason if reason else ''}")
            emit(record)

        log(f"[{index}] heard {h.sentence!r} from {h.source}" + (f" ({h.note})" if h.note else ""))
        if h.command is None:
            done(Outcome.NOT_UNDERSTOOD, h.note or "no command in what was heard")
            continue
        if not h.reliable and not confirm(h):
            done(Outcome.UNRELIABLE, f"the decode is not reliable ({h.note}); not carried out without the operator's "
                                     f"confirmation")
            continue
        why = state.refusal(h.command)
        if why:
            done(Outcome.REFUSED, why)
            continue
        try:
            plan = planner.plan(h.command)
        except PlanError as exc:
            done(Outcome.REFUSED, str(exc))
            continue
        record["plan"] = plan.to_dict()
        for line in plan.lines():
            log(line)
        check = check_plan(plan, cal)
        record["checks"] = check.to_dict()
        if not check.ok:
            for v in check.violations:
                log(f"  violation at step {v.step} ({v.kind}): {v.message}")
            done(Outcome.REFUSED, f"{len(check.violations)} limit violation(s); first: step "
                                  f"{check.violations[0].step}: {check.violations[0].message}")
            continue
        log(f"  checks passed: max joint speed {check.max_joint_speed:.2f} rad/s, moves about {check.seconds:.1f} s")
        if arm is None:
            state.after(h.command, index)
            done(Outcome.PLANNED, "dry run: nothing moved")
            continue
        try:
            record["executed"] = arm.execute(plan)
        except ArmFault as exc:
            record["executed"] = {"stopped": exc.stopped, "step": exc.step}
            done(Outcome.ARM_STOPPED, exc.reason)
            raise
        state.after(h.command, index)
        result = record["executed"]
        if result.get("success") is False:  # only the simulated arm can tell
            done(Outcome.FAILED, f"the task did not succeed in the simulated cell: {result.get('reason', '')}")
        else:
            done(Outcome.EXECUTED)
    return summary
