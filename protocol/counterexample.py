"""What the exhaustive checker reports: counterexamples with shortest, replayable traces.

Value objects only (frozen dataclasses) and the printable forms of the checker's states
and events; :mod:`protocol.checker` builds them.  A :class:`TraceStep` names what happened
in the model's own terms (which vehicle, which message, which cost outcome), so a trace
can be printed, stored in a regression test and replayed with
:func:`protocol.checker.replay`.
"""

from __future__ import annotations

import builtins
from collections.abc import Mapping
from dataclasses import dataclass, field

import networkx as nx

from protocol.machine import MachineState
from protocol.messages import Message, Request, episode_label

__all__ = [
    "EXIT_FOUND",
    "EXIT_INCOMPLETE",
    "EXIT_OK",
    "CheckReport",
    "Counterexample",
    "TraceStep",
    "describe",
    "regression_test",
    "show",
]

EXIT_OK = 0
EXIT_FOUND = 1
#: A run stopped by ``max_states`` before it saw every state, and found nothing.
EXIT_INCOMPLETE = 3

_VERB = {"lose": "lose", "dup": "duplicate", "deliver": "deliver"}
_OUTCOME = {0: "", 1: " [i's move better]", 2: " [i's move worse]", 3: " [i's cost drifted]"}


@dataclass(frozen=True, slots=True)
class TraceStep:
    """One event of a trace.

    ``what`` is ``deliver``, ``lose``, ``dup`` (``vehicle`` is the destination and
    ``message`` the message), ``timer`` (``timer`` names it), ``fault``, ``recover`` or
    ``reached``; ``outcome`` the abstract cost outcome of a delivery (1 better, 2 worse,
    3 drifted, 0 none).
    """

    what: str
    vehicle: int
    message: Message | None = None
    outcome: int = 0
    timer: str = ""

    def format(self) -> str:
        if self.what in _VERB and self.message is not None:
            text = f"{_VERB[self.what]} {describe(self.message)} to {self.vehicle}"
            return text + _OUTCOME[self.outcome]
        if self.what == "timer":
            return f"timeout:{self.timer} at {self.vehicle}"
        name = {"fault": "FaultDetected", "recover": "RecoveryDetected"}.get(self.what)
        return f"{name or 'WaypointReached'} at {self.vehicle}"


@dataclass(frozen=True)
class Counterexample:
    """A property violated in a reachable state, with a shortest trace to it.

    ``steps`` lead from the initial state to where the property breaks; for a property
    of a step, ``flagged`` is that step (taken after ``steps``).  ``state`` shows the
    machines and the messages in flight where ``steps`` end.
    """

    property: str
    detail: str
    steps: tuple[TraceStep, ...]
    state: tuple[str, ...]
    flagged: TraceStep | None = None

    @builtins.property  # the field `property` shadows the name in the class body
    def trace(self) -> tuple[str, ...]:
        """Printable trace, the flagged step marked."""
        out = tuple(s.format() for s in self.steps)
        if self.flagged is not None:
            out = (*out, f"{self.flagged.format()}   <-- {self.property}")
        return out

    def format(self) -> str:
        """Printable trace: one event per line, then the machines at the end."""
        lines = [f"{self.property}: {self.detail}  ({len(self.trace)} steps)"]
        lines += [f"  {k + 1:3d}. {label}" for k, label in enumerate(self.trace)]
        lines += [f"  => {s}" for s in self.state]
        return "\n".join(lines)


@dataclass(frozen=True)
class CheckReport:
    """What :func:`protocol.checker.explore` found.

    ``violations`` holds one shortest counterexample per violated property; ``counts``
    how many states (or steps) violate each; ``covered`` the ``(from, to, trigger)``
    transitions some explored step took.  ``complete`` is false when ``max_states``
    stopped the search: "no violation" is then no statement at all.
    """

    variant: str
    helpers: int
    options: Mapping[str, object]
    states: int
    transitions: int
    final_states: int
    local_states: int
    truncated: bool
    violations: tuple[Counterexample, ...]
    counts: Mapping[str, int]
    seconds: float = 0.0
    acyclic: bool | None = None
    covered: frozenset[tuple[str, str, str]] = frozenset()
    graph: nx.DiGraph | None = field(default=None, repr=False, compare=False)

    @property
    def complete(self) -> bool:
        return not self.truncated

    @property
    def deadlocks(self) -> tuple[Counterexample, ...]:
        return tuple(v for v in self.violations if v.property == "deadlock")

    @property
    def safety(self) -> tuple[Counterexample, ...]:
        return tuple(v for v in self.violations if v.property != "deadlock")

    @property
    def ok(self) -> bool:
        return not self.violations and self.complete

    @property
    def exit_code(self) -> int:
        """1 if anything was violated, else 3 if incomplete, else 0 (``desim check``)."""
        if self.violations:
            return EXIT_FOUND
        return EXIT_OK if self.complete else EXIT_INCOMPLETE

    def summary(self) -> str:
        """Human-readable summary, counterexamples included (what ``desim check`` prints)."""
        return self.format()

    def format(self) -> str:
        """Human-readable summary, counterexamples included."""
        opts = ", ".join(f"{k}={v}" for k, v in self.options.items())
        head = (
            f"{self.variant} with {self.options.get('requesters', 1)} requesters and "
            f"{self.helpers} helpers ({opts}): {self.states} states, "
            f"{self.transitions} transitions, {self.final_states} final, "
            f"{self.seconds:.1f} s"
        )
        lines = [head]
        if self.truncated:
            lines.append(
                f"INCOMPLETE: stopped at max_states={self.states} before every state was "
                "seen; what follows covers only the states explored"
            )
        if not self.violations:
            lines.append(
                "no violation, no deadlock" if self.complete else "no violation found so far"
            )
            return "\n".join(lines)
        counts = ", ".join(f"{k}={v}" for k, v in self.counts.items())
        return "\n".join([*lines, f"violations: {counts}", *(v.format() for v in self.violations)])


def describe(m: Message) -> str:
    name = type(m).__name__
    if isinstance(m, Request):
        return f"Request({m.src}, {episode_label(m.episode)})"
    return f"{name}({m.src}->{m.dst}, {episode_label(m.episode)})"


def show(s: MachineState) -> str:
    bits = [f"v{s.vehicle} {s.role_state}"]
    if s.episode is not None:
        bits.append(episode_label(s.episode))
    if s.peer is not None:
        bits.append(f"peer={s.peer}")
    if s.p_star is not None:
        bits.append(f"p*={s.p_star}")
    if s.candidates:
        bits.append(f"pending={list(s.pending)}")
    if s.offered_to is not None:
        bits.append(f"offered_to={s.offered_to}")
    if s.served is not None:
        bits.append(f"served=({s.served[0]}, {episode_label(s.served[1])})")
    if s.timers:
        bits.append("timers=" + ",".join(n for n, _ in s.timers))
    return " ".join(bits)


def regression_test(
    report: CheckReport, cx: Counterexample, command: str, model: Mapping[str, object]
) -> str:
    """Python source of a test that replays ``cx`` and expects its property again.

    ``model`` holds the :func:`protocol.checker.replay` options of the model the trace
    was found in; ``command`` the command line that found it (quoted in the docstring).
    A change of the tables that removes the finding makes the test fail, so the change
    has to say so (delete or invert the test) rather than pass silently.
    """
    steps = (*cx.steps, *(() if cx.flagged is None else (cx.flagged,)))
    used = sorted({type(s.message).__name__ for s in steps if s.message is not None})
    lines = [
        "# ruff: noqa: E501",
        '"""Regression: the exhaustive checker\'s shortest trace to '
        f"{cx.property} in {report.variant}.",
        "",
        f"Found by ``{command}`` ({report.states:,} states):",
        "",
        *(f"    {k + 1:3d}. {s.format()}" for k, s in enumerate(steps)),
        "",
        f"{cx.detail}.  Written by ``desim check --regression``.",
        '"""',
        "",
        "from protocol.checker import replay",
        "from protocol.counterexample import TraceStep",
        *([f"from protocol.messages import {', '.join(used)}"] if used else []),
        "",
        f"VARIANT = {report.variant!r}",
        f"MODEL = {dict(model)!r}",
        "STEPS = (",
        *(
            f"    TraceStep({s.what!r}, {s.vehicle}, {s.message!r}, {s.outcome}, {s.timer!r}),"
            for s in steps
        ),
        ")",
        "",
        "",
        f"def test_{report.variant}_{cx.property}_trace_still_breaks_it():",
        "    seen = replay(VARIANT, STEPS, **MODEL)",
        f"    assert any(p == {cx.property!r} for _, p, _ in seen), seen",
        "",
    ]
    return "\n".join(lines)
