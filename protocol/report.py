"""What the exhaustive checker reports: counterexamples with shortest traces.

Value objects only (frozen dataclasses) and the printable forms of the
checker's states and events; :mod:`protocol.checker` builds them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import networkx as nx

from protocol.machine import MachineState
from protocol.messages import Message, Request

__all__ = ["PROPERTIES", "STEP_PROPERTIES", "CheckReport", "Counterexample"]

PROPERTIES = (
    "double_assignment",
    "double_assignment_across_episodes",
    "accept_without_offer",
    "two_open_episodes",
    "timer_not_armed",
    "closed_episode_effect",
    "unhandled_event",
    "deadlock",
)
#: properties flagged on a step rather than on a state
STEP_PROPERTIES = frozenset(
    {"accept_without_offer", "two_open_episodes", "closed_episode_effect", "unhandled_event"}
)


@dataclass(frozen=True)
class Counterexample:
    """A property violated in a reachable state, with a shortest trace to it.

    ``trace`` lists the events from the initial state (for a property of a step,
    the flagged step is the last entry); ``state`` shows the machines and the
    messages in flight where the trace ends (before the flagged step).
    """

    property: str
    detail: str
    trace: tuple[str, ...]
    state: tuple[str, ...]

    def format(self) -> str:
        """Printable trace: one event per line, then the machines at the end."""
        lines = [f"{self.property}: {self.detail}  ({len(self.trace)} steps)"]
        lines += [f"  {k + 1:3d}. {label}" for k, label in enumerate(self.trace)]
        lines += [f"  => {s}" for s in self.state]
        return "\n".join(lines)


@dataclass(frozen=True)
class CheckReport:
    """What :func:`explore` found.

    ``violations`` holds one shortest counterexample per violated property;
    ``counts`` how many states (or steps) violate each; ``covered`` the
    ``(from, to, trigger)`` transitions some explored step took; ``exit_code`` is 1 when
    anything was violated (the CLI's exit status), else 0.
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
    acyclic: bool | None = None
    covered: frozenset[tuple[str, str, str]] = frozenset()
    graph: nx.DiGraph | None = field(default=None, repr=False, compare=False)

    @property
    def deadlocks(self) -> tuple[Counterexample, ...]:
        return tuple(v for v in self.violations if v.property == "deadlock")

    @property
    def safety(self) -> tuple[Counterexample, ...]:
        return tuple(v for v in self.violations if v.property != "deadlock")

    @property
    def ok(self) -> bool:
        return not self.violations and not self.truncated

    @property
    def exit_code(self) -> int:
        return 0 if not self.violations else 1

    def summary(self) -> str:
        """Human-readable summary, counterexamples included (what ``desim check`` prints)."""
        return self.format()

    def format(self) -> str:
        """Human-readable summary, counterexamples included."""
        opts = ", ".join(f"{k}={v}" for k, v in self.options.items())
        head = (
            f"{self.variant} with {self.helpers} helpers ({opts}): {self.states} states, "
            f"{self.transitions} transitions, {self.final_states} final"
            + (" [TRUNCATED]" if self.truncated else "")
        )
        if not self.violations:
            return head + "\nno violation, no deadlock"
        counts = ", ".join(f"{k}={v}" for k, v in self.counts.items())
        return "\n".join([head, f"violations: {counts}", *(v.format() for v in self.violations)])


def describe(m: Message) -> str:
    name = type(m).__name__
    if isinstance(m, Request):
        return f"Request({m.src}, e{m.episode})"
    return f"{name}({m.src}->{m.dst}, e{m.episode})"


def show(s: MachineState) -> str:
    bits = [f"v{s.vehicle} {s.role_state}"]
    if s.episode is not None:
        bits.append(f"e{s.episode}")
    if s.peer is not None:
        bits.append(f"peer={s.peer}")
    if s.candidates:
        bits.append(f"pending={list(s.pending)}")
    if s.offered_to is not None:
        bits.append(f"offered_to={s.offered_to}")
    if s.served is not None:
        bits.append(f"served={s.served}")
    if s.timers:
        bits.append("timers=" + ",".join(n for n, _ in s.timers))
    return " ".join(bits)


_VERB = {"lose": "lose", "dup": "duplicate", "deliver": "deliver"}
_OUTCOME = {0: "", 1: " [i's move better]", 2: " [i's move worse]", 3: " [i's cost drifted]"}


def label(label: tuple, items: list[tuple[int, Message]]) -> str:
    """Printable form of a successor label."""
    what = label[0]
    if what in _VERB:
        dst, m = items[label[1]]
        text = f"{_VERB[what]} {describe(m)} to {dst}"
        return text + (_OUTCOME[label[2]] if len(label) > 2 else "")
    if what == "timer":
        return f"timeout:{label[2]} at {label[1]}"
    if what == "fault":
        return f"FaultDetected at {label[1]}"
    if what == "recover":
        return f"RecoveryDetected at {label[1]}"
    if what == "reached":
        return f"WaypointReached at {label[1]}"
    return "(environment event)"
