# ruff: noqa: E501
"""Regression: the exhaustive checker's shortest trace to orphan in hardened.

Found by ``desim check --variant hardened --requesters 2 --helpers 1 --recoveries 0,1 --episodes 2,1 --regression tests/regressions`` (1,031,017 states):

      1. FaultDetected at 1
      2. deliver Request(1, e1.1) to 0
      3. deliver Response(0->1, e1.1) to 1 [i's move better]
      4. timeout:response at 1
      5. deliver Offer(1->0, e1.1) to 0
      6. deliver Accept(0->1, e1.1) to 1
      7. deliver Confirm(1->0, e1.1) to 0
      8. RecoveryDetected at 1

vehicle 0 heads for e1.1, 1 does not count it.  Written by ``desim check --regression``.
"""

from protocol.checker import replay
from protocol.counterexample import TraceStep
from protocol.messages import Accept, Confirm, Offer, Request, Response

VARIANT = "hardened"
MODEL = {
    "requesters": 2,
    "helpers": 1,
    "faults": 1,
    "recoveries": (0, 1),
    "helper_faults": 0,
    "helper_recoveries": 0,
    "max_episodes": (2, 1),
    "fleet_episodes": None,
    "points": "driver",
    "drift": True,
    "max_polls": 0,
}
STEPS = (
    TraceStep("fault", 1, None, 0, ""),
    TraceStep("deliver", 0, Request(src=1, p_star=(0.1, 0.9), episode=1000001), 0, ""),
    TraceStep("deliver", 1, Response(src=0, dst=1, j_ji=1.0, episode=1000001), 1, ""),
    TraceStep("timer", 1, None, 0, "response"),
    TraceStep("deliver", 0, Offer(src=1, dst=0, j_ij=0.5, episode=1000001), 0, ""),
    TraceStep("deliver", 1, Accept(src=0, dst=1, episode=1000001), 0, ""),
    TraceStep("deliver", 0, Confirm(src=1, dst=0, episode=1000001), 0, ""),
    TraceStep("recover", 1, None, 0, ""),
)


def test_hardened_orphan_trace_still_breaks_it():
    seen = replay(VARIANT, STEPS, **MODEL)
    assert any(p == "orphan" for _, p, _ in seen), seen
