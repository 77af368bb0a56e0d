# ruff: noqa: E501
"""Regression: the exhaustive checker's shortest trace to double_point in hardened.

Found by ``desim check --variant hardened --requesters 2 --helpers 1 --recoveries 0,1 --episodes 2,1 --regression tests/regressions`` (1,031,017 states):

      1. FaultDetected at 0
      2. deliver Request(0, e0.1) to 1
      3. deliver Response(1->0, e0.1) to 0 [i's move better]
      4. timeout:response at 0
      5. deliver Offer(0->1, e0.1) to 1
      6. deliver Accept(1->0, e0.1) to 0
      7. deliver Confirm(0->1, e0.1) to 1
      8. FaultDetected at 1
      9. deliver Decline(1->0, e0.1) to 0
     10. deliver Request(1, e1.1) to 2
     11. deliver Response(2->1, e1.1) to 1 [i's move better]
     12. timeout:rerequest at 0
     13. timeout:response at 1
     14. deliver Offer(1->2, e1.1) to 2
     15. deliver Accept(2->1, e1.1) to 1
     16. deliver Confirm(1->2, e1.1) to 2
     17. RecoveryDetected at 1
     18. deliver Request(0, e0.2) to 1
     19. deliver Response(1->0, e0.2) to 0 [i's move better]
     20. timeout:response at 0
     21. deliver Offer(0->1, e0.2) to 1
     22. deliver Accept(1->0, e0.2) to 0
     23. deliver Confirm(0->1, e0.2) to 1

vehicles 1 (for 0) and 2 (for 1) head for (0.5, 0.5).  Written by ``desim check --regression``.
"""

from protocol.checker import replay
from protocol.counterexample import TraceStep
from protocol.messages import Accept, Confirm, Decline, Offer, Request, Response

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
    TraceStep("fault", 0, None, 0, ""),
    TraceStep("deliver", 1, Request(src=0, p_star=(0.5, 0.5), episode=1), 0, ""),
    TraceStep("deliver", 0, Response(src=1, dst=0, j_ji=1.0, episode=1), 1, ""),
    TraceStep("timer", 0, None, 0, "response"),
    TraceStep("deliver", 1, Offer(src=0, dst=1, j_ij=0.5, episode=1), 0, ""),
    TraceStep("deliver", 0, Accept(src=1, dst=0, episode=1), 0, ""),
    TraceStep("deliver", 1, Confirm(src=0, dst=1, episode=1), 0, ""),
    TraceStep("fault", 1, None, 0, ""),
    TraceStep("deliver", 0, Decline(src=1, dst=0, episode=1), 0, ""),
    TraceStep("deliver", 2, Request(src=1, p_star=(0.5, 0.5), episode=1000001), 0, ""),
    TraceStep("deliver", 1, Response(src=2, dst=1, j_ji=1.0, episode=1000001), 1, ""),
    TraceStep("timer", 0, None, 0, "rerequest"),
    TraceStep("timer", 1, None, 0, "response"),
    TraceStep("deliver", 2, Offer(src=1, dst=2, j_ij=0.5, episode=1000001), 0, ""),
    TraceStep("deliver", 1, Accept(src=2, dst=1, episode=1000001), 0, ""),
    TraceStep("deliver", 2, Confirm(src=1, dst=2, episode=1000001), 0, ""),
    TraceStep("recover", 1, None, 0, ""),
    TraceStep("deliver", 1, Request(src=0, p_star=(0.5, 0.5), episode=2), 0, ""),
    TraceStep("deliver", 0, Response(src=1, dst=0, j_ji=1.0, episode=2), 1, ""),
    TraceStep("timer", 0, None, 0, "response"),
    TraceStep("deliver", 1, Offer(src=0, dst=1, j_ij=0.5, episode=2), 0, ""),
    TraceStep("deliver", 0, Accept(src=1, dst=0, episode=2), 0, ""),
    TraceStep("deliver", 1, Confirm(src=0, dst=1, episode=2), 0, ""),
)


def test_hardened_double_point_trace_still_breaks_it():
    seen = replay(VARIANT, STEPS, **MODEL)
    assert any(p == "double_point" for _, p, _ in seen), seen
