"""protocol.counterexample: printable traces, reports and their exit statuses."""

from __future__ import annotations

from protocol.checker import explore
from protocol.counterexample import EXIT_INCOMPLETE, Counterexample, TraceStep, describe
from protocol.messages import Offer, Request


def test_trace_steps_print_what_happened_to_whom():
    assert TraceStep("deliver", 1, Offer(0, 1, 0.5, 1), 0).format().startswith("deliver Offer")
    assert "to 1" in TraceStep("lose", 1, Request(0, (0.5, 0.5), 2), 0).format()
    assert TraceStep("timer", 0, None, 0, "reply").format() == "timeout:reply at 0"
    assert TraceStep("fault", 2).format() == "FaultDetected at 2"
    assert TraceStep("recover", 2).format() == "RecoveryDetected at 2"
    assert TraceStep("reached", 3).format() == "WaypointReached at 3"
    assert describe(Request(0, (0.5, 0.5), 2)) == "Request(0, e0.2)"


def test_reports_say_what_was_found_and_exit_by_it():
    bad = explore("paper")
    assert bad.exit_code == 1 and not bad.ok and bad.complete
    text = bad.format()
    assert "violations: " in text and "double_assignment" in text
    for cx in bad.violations:
        if cx.flagged is not None:  # a step property: the offending step is marked
            assert cx.trace[-1].endswith(f"<-- {cx.property}")
            assert len(cx.trace) == len(cx.steps) + 1
        else:  # a state property: the trace leads into the state
            assert cx.trace == tuple(s.format() for s in cx.steps)
    step = Counterexample("one_open_episode", "x", bad.violations[0].steps, (),
                          flagged=TraceStep("fault", 0))  # fmt: skip
    assert step.trace[-1] == "FaultDetected at 0   <-- one_open_episode"
    assert len(step.trace) == len(step.steps) + 1
    assert f"({len(cx.trace)} steps)" in cx.format()
    good = explore("hardened")
    assert good.exit_code == 0 and good.ok and good.format().endswith("no violation, no deadlock")
    cut = explore("hardened", max_states=50)
    assert cut.exit_code == EXIT_INCOMPLETE == 3 and not cut.ok
    assert "INCOMPLETE" in cut.format() and cut.format().endswith("no violation found so far")
