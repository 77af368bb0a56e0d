"""One test per table row of both variants, with expectations written by hand.

Each case gives a start state, an event, the row it must hit (index in the
(state, event) entry), the states the step passes and the actions it emits, as
read from the seed's Figure 2 / docs/reading.md 3.4 (paper) and our hardened and robust designs
(docs/protocol.md); the
expectations are not read back from the tables.  A separate test checks that
the cases cover every row of every table.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.config import ProtocolConfig
from protocol.fsm import AUTO, VARIANTS
from protocol.machine import (
    MachineState,
    ProtocolError,
    _choose,
    _Draft,
    initial_state,
    step,
)
from protocol.messages import (
    Accept,
    CancelTimer,
    ClearWaypoint,
    Confirm,
    Decline,
    FaultDetected,
    Note,
    Offer,
    Received,
    RecoveryDetected,
    Request,
    Response,
    Send,
    SetWaypoint,
    StartTimer,
    TimerFired,
    WaypointReached,
)

P = (0.5, 0.5)  # requester 0's p*
Q = (0.2, 0.3)  # a fresh p*
E1, E2 = 1, 2  # vehicle 0's first and second episodes
F = 2_000_001  # vehicle 2's first episode


def r_wait(**kw) -> MachineState:
    base = dict(faulty=True, p_star=P, episode_counter=1, timers=(("rerequest", 3),), timer_seq=3)
    return MachineState(0, "Waiting", **(base | kw))


def r_served() -> MachineState:
    return MachineState(0, "Waiting", faulty=True, p_star=P, episode_counter=1, served=(1, E1))


def r_wresp(candidates=(), responders=(), episode=E1) -> MachineState:
    return MachineState(
        0,
        "WaitingResponse",
        faulty=True,
        episode=episode,
        episode_counter=episode,
        p_star=P,
        candidates=candidates,
        responders=responders,
        timers=(("response", 1),),
        timer_seq=1,
    )


def r_wreply(candidates=((2, 1.0, 0.5),)) -> MachineState:
    return MachineState(
        0,
        "WaitingReply",
        faulty=True,
        episode=E1,
        episode_counter=1,
        p_star=P,
        candidates=candidates,
        responders=(1, 2),
        offered_to=1,
        timers=(("reply", 2),),
        timer_seq=2,
    )


def h(state: str, timer: tuple[str, int] | None = None, **kw) -> MachineState:
    base = dict(episode=E1, p_star=P, peer=0, j_ji=1.0, last_episodes=((0, E1),))
    if timer:
        base.update(timers=(timer,), timer_seq=timer[1])
    return MachineState(1, state, **(base | kw))


H_IDLE = MachineState(1, "AcceptingRequests")
H_SEEN = MachineState(1, "AcceptingRequests", last_episodes=((0, E1),))
H_WO = h("WaitingOffer", ("offer", 1))
H_WC = h("WaitingConfirm", ("confirm", 2))
H_MV = h("MovingToWaypoint", ("waypoint", 3))


def req(src=0, e=E1, p=P, cost=1.0):
    return Received(Request(src, p, e), cost)


def resp(src=1, e=E1, j_ji=1.0, cost=0.5, dst=0):
    return Received(Response(src, dst, j_ji, e), cost)


def offer(src=0, dst=1, e=E1, j_ij=0.5, cost=None):
    return Received(Offer(src, dst, j_ij, e), cost)


def acc(src=1, dst=0, e=E1):
    return Received(Accept(src, dst, e))


def dec(src=0, dst=1, e=E1):
    return Received(Decline(src, dst, e))


def conf(src=0, dst=1, e=E1):
    return Received(Confirm(src, dst, e))


def tmr(name, token):
    return TimerFired(name, token)


FAULT, RECOVER, REACHED = FaultDetected(Q), RecoveryDetected(), WaypointReached()

# (id, variants, start, event, row index, path, actions, extra check)
# variants: "P" paper, "H" hardened, "PH" both (same outcome), "R" robust (added below to
# every hardened case it shares); "note" = ignored.
N = None
CASES = [
    # ---------------- helper: AcceptingRequests
    ("ar-request", "PH", H_IDLE, req(), 0, "SendingResponse WaitingOffer", "Response>0 +offer",
     lambda s: (s.peer, s.episode, s.j_ji, s.p_star) == (0, E1, 1.0, P)),
    ("ar-request-dup", "H", H_SEEN, req(), 1, "", "note", N),
    ("ar-response", "P", H_IDLE, resp(src=2, dst=1), 0, "", "note", N),
    ("ar-response-rel", "H", H_IDLE, resp(src=2, dst=1), 0, "", "Decline>2", N),
    ("ar-offer", "P", H_IDLE, offer(), 0, "", "note", N),
    ("ar-offer-rel", "H", H_IDLE, offer(), 0, "", "Decline>0", N),
    ("ar-accept", "P", H_IDLE, acc(src=2, dst=1), 0, "", "note", N),
    ("ar-accept-rel", "H", H_IDLE, acc(src=2, dst=1), 0, "", "Decline>2", N),
    ("ar-decline", "PH", H_IDLE, dec(), 0, "", "note", N),
    ("ar-confirm", "H", H_IDLE, conf(), 0, "", "note", N),
    ("ar-fault", "PH", H_IDLE, FAULT, 0, "SendingRequest WaitingResponse", "Request* +response",
     lambda s: s.faulty and s.p_star == Q and s.episode == 1_000_001),
    ("ar-recover", "PH", H_IDLE, RECOVER, 0, "", "note", N),
    ("ar-reached", "PH", H_IDLE, REACHED, 0, "", "note", N),
    # ---------------- helper: WaitingOffer
    ("wo-offer-better", "P", H_WO, offer(), 0, "AcceptingOffer MovingToWaypoint",
     "-offer Accept>0 Wp +waypoint", N),
    ("wo-offer-better-h", "H", H_WO, offer(), 0, "AcceptingOffer WaitingConfirm",
     "-offer Accept>0 +confirm", lambda s: s.peer == 0),
    ("wo-offer-worse", "PH", H_WO, offer(j_ij=1.5), 1, "RejectingOffer AcceptingRequests",
     "-offer Decline>0", lambda s: s.peer is None and s.episode is None),
    ("wo-offer-drift", "PH", H_WO, offer(cost=0.25), 1, "RejectingOffer AcceptingRequests",
     "-offer Decline>0", N),
    ("wo-offer-stale", "H", H_WO, offer(e=E2), 2, "", "Decline>0", lambda s: s == H_WO),
    ("wo-decline", "PH", H_WO, dec(), 0, "AcceptingRequests", "-offer", N),
    ("wo-decline-other", "H", H_WO, dec(e=E2), 1, "", "note", N),
    ("wo-timeout", "PH", H_WO, tmr("offer", 1), 0, "AcceptingRequests", "",
     lambda s: s.timers == ()),
    ("wo-request", "P", H_WO, req(src=2, e=F, p=Q), 0, "", "note", N),
    ("wo-rerequest", "H", H_WO, req(e=E2), 0, "SendingResponse WaitingOffer",
     "-offer Response>0 +offer", lambda s: s.episode == E2),
    ("wo-request-busy", "H", H_WO, req(src=2, e=F, p=Q), 1, "", "note", N),
    ("wo-response", "P", H_WO, resp(src=2, dst=1), 0, "", "note", N),
    ("wo-response-rel", "H", H_WO, resp(src=2, dst=1), 0, "", "Decline>2", N),
    ("wo-accept", "P", H_WO, acc(src=2, dst=1), 0, "", "note", N),
    ("wo-accept-rel", "H", H_WO, acc(src=2, dst=1), 0, "", "Decline>2", N),
    ("wo-confirm", "H", H_WO, conf(), 0, "", "note", N),
    ("wo-fault", "P", H_WO, FAULT, 0, "SendingRequest WaitingResponse",
     "-offer Request* +response", N),
    ("wo-fault-h", "H", H_WO, FAULT, 0, "SendingRequest WaitingResponse",
     "-offer Decline>0 Request* +response", N),
    ("wo-recover", "PH", H_WO, RECOVER, 0, "", "note", N),
    ("wo-reached", "PH", H_WO, REACHED, 0, "", "note", N),
    # ---------------- helper: WaitingConfirm (hardened)
    ("wc-confirm", "H", H_WC, conf(), 0, "MovingToWaypoint", "-confirm Wp +waypoint", N),
    ("wc-confirm-other", "H", H_WC, conf(e=E2), 1, "", "note", N),
    ("wc-decline", "H", H_WC, dec(), 0, "AcceptingRequests", "-confirm", N),
    ("wc-decline-other", "H", H_WC, dec(e=E2), 1, "", "note", N),
    ("wc-timeout", "H", H_WC, tmr("confirm", 2), 0, "AcceptingRequests", "Decline>0", N),
    ("wc-offer-dup", "H", H_WC, offer(), 0, "", "note", N),
    ("wc-offer-other", "H", H_WC, offer(src=2, e=F), 1, "", "Decline>2", N),
    ("wc-rerequest", "H", H_WC, req(e=E2), 0, "SendingResponse WaitingOffer",
     "-confirm Response>0 +offer", N),
    ("wc-request-busy", "H", H_WC, req(src=2, e=F, p=Q), 1, "", "note", N),
    ("wc-response", "H", H_WC, resp(src=2, dst=1), 0, "", "Decline>2", N),
    ("wc-accept", "H", H_WC, acc(src=2, dst=1), 0, "", "Decline>2", N),
    ("wc-fault", "H", H_WC, FAULT, 0, "SendingRequest WaitingResponse",
     "-confirm Decline>0 Request* +response", N),
    ("wc-recover", "H", H_WC, RECOVER, 0, "", "note", N),
    ("wc-reached", "H", H_WC, REACHED, 0, "", "note", N),
    # ---------------- helper: MovingToWaypoint
    ("mv-timeout", "PH", H_MV, tmr("waypoint", 3), 0, "AcceptingRequests", "ClrWp", N),
    ("mv-reached-exit", "PH", H_MV, REACHED, 0, "AcceptingRequests", "-waypoint ClrWp", "exit"),
    ("mv-reached-wait", "PH", H_MV, REACHED, 1, "", "note", N),
    ("mv-request", "PH", H_MV, req(src=2, e=F, p=Q), 0, "", "note", N),
    ("mv-offer", "P", H_MV, offer(src=2, e=F), 0, "", "note", N),
    ("mv-offer-dup", "H", H_MV, offer(), 0, "", "note", N),
    ("mv-offer-other", "H", H_MV, offer(src=2, e=F), 1, "", "Decline>2", N),
    ("mv-confirm", "H", H_MV, conf(), 0, "", "note", N),
    ("mv-decline", "PH", H_MV, dec(), 0, "", "note", N),
    ("mv-response", "P", H_MV, resp(src=2, dst=1), 0, "", "note", N),
    ("mv-response-rel", "H", H_MV, resp(src=2, dst=1), 0, "", "Decline>2", N),
    ("mv-accept", "P", H_MV, acc(src=2, dst=1), 0, "", "note", N),
    ("mv-accept-rel", "H", H_MV, acc(src=2, dst=1), 0, "", "Decline>2", N),
    ("mv-fault", "P", H_MV, FAULT, 0, "SendingRequest WaitingResponse",
     "-waypoint ClrWp Request* +response", N),
    ("mv-fault-h", "H", H_MV, FAULT, 0, "SendingRequest WaitingResponse",
     "-waypoint ClrWp Decline>0 Request* +response", N),
    ("mv-recover", "PH", H_MV, RECOVER, 0, "", "note", N),
    # ---------------- requester: Waiting
    ("w-fault", "PH", r_wait(), FAULT, 0, "SendingRequest WaitingResponse",
     "-rerequest Request* +response", lambda s: s.p_star == Q and s.episode == E2),
    ("w-rerequest", "PH", r_wait(), tmr("rerequest", 3), 0, "SendingRequest WaitingResponse",
     "Request* +response", lambda s: s.p_star == P and s.episode == E2),
    ("w-recover", "PH", r_wait(), RECOVER, 0, "AcceptingRequests", "-rerequest",
     lambda s: not s.faulty and s.p_star is None),
    ("w-request", "PH", r_wait(), req(src=2, e=F, p=Q), 0, "", "note", N),
    ("w-response", "P", r_wait(), resp(), 0, "", "note", N),
    ("w-response-rel", "H", r_wait(), resp(), 0, "", "Decline>1", N),
    ("w-offer", "P", r_wait(), offer(src=2, dst=0, e=F), 0, "", "note", N),
    ("w-offer-rel", "H", r_wait(), offer(src=2, dst=0, e=F), 0, "", "Decline>2", N),
    ("w-accept", "P", r_wait(), acc(), 0, "", "note", N),
    ("w-accept-dup", "H", r_served(), acc(), 0, "", "note", N),
    ("w-accept-late", "H", r_served(), acc(src=2), 1, "", "Decline>2", N),
    ("w-decline", "P", r_wait(), dec(src=1, dst=0), 0, "", "note", N),
    ("w-withdrawn", "H", r_served(), dec(src=1, dst=0), 0, "", "+rerequest",
     lambda s: s.served is None and s.role_state == "Waiting"),
    ("w-decline-late", "H", r_served(), dec(src=2, dst=0), 1, "", "note", N),
    ("w-confirm", "H", r_wait(), conf(src=2, dst=0, e=F), 0, "", "note", N),
    ("w-reached", "PH", r_wait(), REACHED, 0, "", "note", N),
    # ---------------- requester: WaitingResponse
    ("wr-better", "P", r_wresp(), resp(), 0, "AcceptingResponse WaitingResponse", "",
     lambda s: s.candidates == ((1, 1.0, 0.5),)),
    ("wr-better-h", "H", r_wresp(), resp(), 1, "AcceptingResponse WaitingResponse", "",
     lambda s: s.candidates == ((1, 1.0, 0.5),) and s.responders == (1,)),
    ("wr-worse", "P", r_wresp(), resp(cost=1.0), 1, "EarlyReject WaitingResponse", "Decline>1",
     lambda s: s.candidates == ()),
    ("wr-worse-h", "H", r_wresp(), resp(cost=1.5), 2, "EarlyReject WaitingResponse",
     "Decline>1", lambda s: s.responders == (1,)),
    ("wr-dup", "H", r_wresp(((1, 1.0, 0.5),), (1,)), resp(cost=0.9), 0, "", "note", N),
    ("wr-stale", "H", r_wresp(episode=E2), resp(e=E1), 3, "", "Decline>1", N),
    ("wr-timeout-offer", "PH", r_wresp(((1, 1.0, 0.5), (2, 1.0, 0.8))), tmr("response", 1), 0,
     "SendingOffer WaitingReply", "Offer>1 +reply",
     lambda s: s.offered_to == 1 and s.pending == (2,)),
    ("wr-timeout-none", "PH", r_wresp(), tmr("response", 1), 1, "Waiting", "+rerequest",
     lambda s: s.episode is None),
    ("wr-request", "PH", r_wresp(), req(src=2, e=F, p=Q), 0, "", "note", N),
    ("wr-offer", "P", r_wresp(), offer(src=2, dst=0, e=F), 0, "", "note", N),
    ("wr-offer-rel", "H", r_wresp(), offer(src=2, dst=0, e=F), 0, "", "Decline>2", N),
    ("wr-accept", "P", r_wresp(), acc(), 0, "", "note", N),
    ("wr-accept-rel", "H", r_wresp(), acc(), 0, "", "Decline>1", N),
    ("wr-decline", "P", r_wresp(((2, 1.0, 0.5),)), dec(src=2, dst=0), 0, "", "note", N),
    ("wr-withdrew", "H", r_wresp(((2, 1.0, 0.5),)), dec(src=2, dst=0), 0, "", "",
     lambda s: s.candidates == ()),
    ("wr-decline-late", "H", r_wresp(((2, 1.0, 0.5),)), dec(src=3, dst=0), 1, "", "note", N),
    ("wr-confirm", "H", r_wresp(), conf(src=2, dst=0, e=F), 0, "", "note", N),
    ("wr-fault", "PH", r_wresp(), FAULT, 0, "", "", lambda s: s.p_star == Q),
    ("wr-recover", "P", r_wresp(((1, 1.0, 0.5),)), RECOVER, 0, "AcceptingRequests",
     "-response", lambda s: not s.faulty and s.candidates == ()),
    ("wr-recover-h", "H", r_wresp(((1, 1.0, 0.5), (2, 1.0, 0.6))), RECOVER, 0,
     "AcceptingRequests", "-response Decline>1 Decline>2", N),
    ("wr-reached", "PH", r_wresp(), REACHED, 0, "", "note", N),
    # ---------------- requester: WaitingReply (offered to 1, 2 pending)
    ("wy-accept", "P", r_wreply(), acc(), 0, "DeclinePending Waiting",
     "-reply Decline>2 +rerequest", lambda s: s.candidates == () and s.episode is None),
    ("wy-accept-any", "P", r_wreply(), acc(src=3), 0, "DeclinePending Waiting",
     "-reply Decline>2 +rerequest", N),
    ("wy-accept-h", "H", r_wreply(), acc(), 0, "DeclinePending Waiting",
     "-reply Confirm>1 Decline>2", lambda s: s.served == (1, E1)),
    ("wy-accept-late", "H", r_wreply(), acc(src=3), 1, "", "Decline>3", N),
    ("wy-decline-next", "PH", r_wreply(), dec(src=1, dst=0), 0, "SendingOffer WaitingReply",
     "-reply Offer>2 +reply", lambda s: s.offered_to == 2),
    ("wy-decline-none", "PH", r_wreply(()), dec(src=1, dst=0), 1, "Waiting",
     "-reply +rerequest", N),
    ("wy-withdrew", "H", r_wreply(), dec(src=2, dst=0), 2, "", "", lambda s: s.pending == ()),
    ("wy-decline-late", "H", r_wreply(), dec(src=3, dst=0), 3, "", "note", N),
    ("wy-timeout-next", "P", r_wreply(), tmr("reply", 2), 0, "SendingOffer WaitingReply",
     "Offer>2 +reply", N),
    ("wy-timeout-next-h", "H", r_wreply(), tmr("reply", 2), 0, "SendingOffer WaitingReply",
     "Decline>1 Offer>2 +reply", N),
    ("wy-timeout-none", "P", r_wreply(()), tmr("reply", 2), 1, "Waiting", "+rerequest", N),
    ("wy-timeout-none-h", "H", r_wreply(()), tmr("reply", 2), 1, "Waiting",
     "Decline>1 +rerequest", N),
    ("wy-response", "P", r_wreply(), resp(src=3), 0, "", "note", N),
    ("wy-response-dup", "H", r_wreply(), resp(src=2), 0, "", "note", N),
    ("wy-response-late", "H", r_wreply(), resp(src=3), 1, "", "Decline>3", N),
    ("wy-request", "PH", r_wreply(), req(src=2, e=F, p=Q), 0, "", "note", N),
    ("wy-offer", "P", r_wreply(), offer(src=3, dst=0, e=F), 0, "", "note", N),
    ("wy-offer-rel", "H", r_wreply(), offer(src=3, dst=0, e=F), 0, "", "Decline>3", N),
    ("wy-confirm", "H", r_wreply(), conf(src=2, dst=0, e=F), 0, "", "note", N),
    ("wy-fault", "PH", r_wreply(), FAULT, 0, "", "", lambda s: s.p_star == Q),
    ("wy-recover", "P", r_wreply(), RECOVER, 0, "AcceptingRequests", "-reply", N),
    ("wy-recover-h", "H", r_wreply(), RECOVER, 0, "AcceptingRequests",
     "-reply Decline>1 Decline>2", N),
    ("wy-reached", "PH", r_wreply(), REACHED, 0, "", "note", N),
]  # fmt: skip

# robust is hardened plus holds and releases: every hardened case holds for it but these
_ROBUST_DIFFERS = {
    "ar-confirm", "ar-decline", "ar-fault", "wo-decline", "wo-decline-other", "wo-confirm",
    "wo-fault-h", "wc-confirm-other", "wc-decline", "wc-decline-other", "wc-fault",
    "mv-timeout", "mv-reached-exit", "mv-decline", "mv-fault-h", "w-fault", "w-recover",
    "w-confirm", "wr-confirm", "wy-accept-h", "wy-confirm",
}  # fmt: skip
G = 1_000_001  # vehicle 1's own first episode: helper 2 serves it while 1 is healthy again


def held(state: MachineState, poll: int | None = None) -> MachineState:
    """``state`` of a vehicle still held by the helper (2) of its own episode."""
    timers = state.timers + ((("poll", poll),) if poll else ())
    seq = max([state.timer_seq, *(t for _, t in timers)])
    if state.vehicle == 0:
        return state.__class__(**{**_fields(state), "served": (1, E1), "timers": timers,
                                  "timer_seq": seq})  # fmt: skip
    return state.__class__(**{**_fields(state), "served": (2, G), "timers": timers,
                              "timer_seq": seq, "episode_counter": 1})  # fmt: skip


def _fields(s: MachineState) -> dict:
    return {n: getattr(s, n) for n in MachineState.__slots__}


ROBUST_CASES = [
    ("ar-confirm-r", "R", H_IDLE, conf(), 0, "", "Decline>0", N),
    ("ar-decline-r", "R", H_IDLE, dec(), 1, "", "note", N),
    ("ar-released", "R", held(H_IDLE, 4), dec(src=2, dst=1, e=G), 0, "", "-poll",
     lambda s: s.served is None and s.timers == ()),
    ("ar-fault-r", "R", H_IDLE, FAULT, 1, "SendingRequest WaitingResponse", "Request* +response",
     N),
    ("ar-fault-held", "R", held(H_IDLE), FAULT, 0, "Waiting", "",
     lambda s: s.faulty and s.p_star == Q and s.served == (2, G) and s.episode is None),
    ("ar-poll", "R", held(H_IDLE, 4), tmr("poll", 4), 0, "", "Confirm>2 +poll",
     lambda s: s.polls == 1),
    ("wo-decline-r", "R", H_WO, dec(), 1, "AcceptingRequests", "-offer", N),
    ("wo-decline-other-r", "R", H_WO, dec(e=E2), 2, "", "note", N),
    ("wo-released", "R", held(H_WO), dec(src=2, dst=1, e=G), 0, "", "",
     lambda s: s.served is None and s.role_state == "WaitingOffer"),
    ("wo-confirm-r", "R", H_WO, conf(), 0, "", "Decline>0", N),
    ("wo-fault-r", "R", H_WO, FAULT, 1, "SendingRequest WaitingResponse",
     "-offer Decline>0 Request* +response", N),
    ("wo-fault-held", "R", held(H_WO), FAULT, 0, "Waiting", "-offer Decline>0",
     lambda s: s.faulty and s.peer is None),
    ("wo-poll", "R", held(H_WO, 4), tmr("poll", 4), 0, "", "Confirm>2 +poll", N),
    ("wc-confirm-other-r", "R", H_WC, conf(e=E2), 1, "", "Decline>0", N),
    ("wc-decline-r", "R", H_WC, dec(), 1, "AcceptingRequests", "-confirm Decline>0", N),
    ("wc-decline-other-r", "R", H_WC, dec(e=E2), 2, "", "note", N),
    ("wc-released", "R", held(H_WC), dec(src=2, dst=1, e=G), 0, "", "",
     lambda s: s.served is None),
    ("wc-fault-r", "R", H_WC, FAULT, 1, "SendingRequest WaitingResponse",
     "-confirm Decline>0 Request* +response", N),
    ("wc-fault-held", "R", held(H_WC), FAULT, 0, "Waiting", "-confirm Decline>0", N),
    ("wc-poll", "R", held(H_WC, 4), tmr("poll", 4), 0, "", "Confirm>2 +poll", N),
    ("mv-timeout-r", "R", H_MV, tmr("waypoint", 3), 0, "AcceptingRequests", "ClrWp Decline>0",
     N),
    ("mv-reached-exit-r", "R", H_MV, REACHED, 0, "AcceptingRequests",
     "-waypoint ClrWp Decline>0", "exit"),
    # robust requesters never cancel a confirmed helper: a Decline of ours is stale
    ("mv-cancelled", "R", H_MV, dec(), 1, "", "note", lambda s: s.peer == 0),
    ("mv-decline-other-r", "R", H_MV, dec(src=2, e=F), 1, "", "note", N),
    ("mv-released", "R", held(H_MV), dec(src=2, dst=1, e=G), 0, "", "",
     lambda s: s.served is None and s.role_state == "MovingToWaypoint"),
    ("mv-confirm-other-r", "R", H_MV, conf(src=2, e=F), 1, "", "Decline>2", N),
    ("mv-fault-r", "R", H_MV, FAULT, 1, "SendingRequest WaitingResponse",
     "-waypoint ClrWp Decline>0 Request* +response", N),
    ("mv-fault-held", "R", held(H_MV), FAULT, 0, "Waiting", "-waypoint ClrWp Decline>0", N),
    ("mv-poll", "R", held(H_MV, 4), tmr("poll", 4), 0, "", "Confirm>2 +poll", N),
    ("w-fault-r", "R", r_wait(), FAULT, 1, "SendingRequest WaitingResponse",
     "-rerequest Request* +response", lambda s: s.p_star == Q and s.episode == E2),
    ("w-fault-held", "R", r_served(), FAULT, 0, "", "", lambda s: s.p_star == Q),
    ("w-recover-r", "R", r_wait(), RECOVER, 1, "AcceptingRequests", "-rerequest",
     lambda s: not s.faulty and s.served is None),
    ("w-recover-held", "R", held(r_served(), 4), RECOVER, 0, "AcceptingRequests",
     "+poll", lambda s: not s.faulty and s.served == (1, E1)),
    ("w-confirm-r", "R", r_wait(), conf(src=2, dst=0, e=F), 0, "", "Decline>2", N),
    ("w-poll", "R", held(r_served(), 4), tmr("poll", 4), 0, "", "Confirm>1 +poll",
     lambda s: s.polls == 1),
    ("wr-confirm-r", "R", r_wresp(), conf(src=2, dst=0, e=F), 0, "", "Decline>2", N),
    ("wy-accept-r", "R", r_wreply(), acc(), 0, "DeclinePending Waiting",
     "-reply Confirm>1 Decline>2 +poll", lambda s: s.served == (1, E1) and s.polls == 0),
    ("wy-confirm-r", "R", r_wreply(), conf(src=2, dst=0, e=F), 0, "", "Decline>2", N),
]  # fmt: skip
CASES = [
    (c[0], c[1] + ("R" if "H" in c[1] and c[0] not in _ROBUST_DIFFERS else ""), *c[2:])
    for c in CASES
] + ROBUST_CASES

# transient states' auto rows each case passes through (checked via the path)
_AUTO_OF = {
    "SendingResponse", "AcceptingOffer", "RejectingOffer", "SendingRequest",
    "AcceptingResponse", "EarlyReject", "SendingOffer", "DeclinePending",
}  # fmt: skip


def _summary(actions) -> str:
    out = []
    for a in actions:
        if isinstance(a, Send):
            m = a.message
            out.append("Request*" if isinstance(m, Request) else f"{type(m).__name__}>{m.dst}")
        elif isinstance(a, StartTimer):
            out.append(f"+{a.name}")
        elif isinstance(a, CancelTimer):
            out.append(f"-{a.name}")
        elif isinstance(a, SetWaypoint):
            out.append("Wp")
        elif isinstance(a, ClearWaypoint):
            out.append("ClrWp")
        elif isinstance(a, Note):
            out.append("note")
    return " ".join(out)


def _params():
    for case in CASES:
        for letter in case[1]:
            variant = {"P": "paper", "H": "hardened", "R": "robust"}[letter]
            yield pytest.param(variant, *case[2:], id=f"{variant}-{case[0]}")


@pytest.mark.parametrize(
    ("variant", "start", "event", "row", "path", "acts", "check"), list(_params())
)
def test_row(variant, start, event, row, path, acts, check):
    config = ProtocolConfig(variant=variant, exit_on_waypoint=check == "exit")
    new, actions, transitions = step(start, event, config)
    assert " ".join(t.to_state for t in transitions) == path
    assert _summary(actions) == acts
    if path:
        assert new.role_state == path.split()[-1]
        assert transitions[0].from_state == start.role_state
    else:
        assert new.role_state == start.role_state
    if acts == "note":
        assert new == start  # IGNORE changes nothing
    if callable(check):
        assert check(new)
    # the case hits the row it claims (the coverage test below relies on it)
    var = VARIANTS[variant]
    rows = var.table[(start.role_state, _kind(event))]
    chosen = _choose(var, rows, _draft(start, event, config), "?", "?")
    assert rows.index(chosen) == row


def _kind(event) -> str:
    from protocol.messages import event_kind

    return event_kind(event)


def _draft(start, event, config):
    d = _Draft(start, event, config)
    if isinstance(event, TimerFired):
        d.timer_dict.pop(event.name, None)
    return d


def test_cases_cover_every_row():
    for name, var in VARIANTS.items():
        letter = name[0].upper()
        hit = set()
        for case in CASES:
            if letter in case[1]:
                start, event, row, path = case[2], case[3], case[4], case[5]
                hit.add((start.role_state, _kind(event), row))
                for s in path.split():
                    if s in _AUTO_OF:
                        hit.add((s, AUTO, 0))
        rows = {(s, k, i) for (s, k), rs in var.table.items() for i in range(len(rs))}
        assert rows - hit == set(), f"{name}: rows without a test"
        assert hit - rows == set(), f"{name}: tests of rows that do not exist"


@pytest.mark.parametrize("variant", ["paper", "hardened", "robust"])
def test_unhandled_event_names_role_state_and_event(variant):
    config = ProtocolConfig(variant=variant)
    with pytest.raises(ProtocolError) as err:
        step(
            H_IDLE.__class__(1, "AcceptingRequests", timers=(("reply", 1),)),
            tmr("reply", 1),
            config,
        )
    text = str(err.value)
    assert "role=helper" in text and "state=AcceptingRequests" in text
    assert "event=timeout:reply" in text
    assert (err.value.role, err.value.state, err.value.event) == (
        "helper",
        "AcceptingRequests",
        "timeout:reply",
    )


def test_paper_does_not_know_confirm():
    with pytest.raises(ProtocolError, match="state=WaitingOffer, event=Confirm"):
        step(H_WO, conf(), ProtocolConfig())


def test_stale_timer_is_dropped():
    new, actions, transitions = step(H_WO, tmr("offer", 99), ProtocolConfig())
    assert new == H_WO and transitions == ()
    assert isinstance(actions[0], Note) and "stale" in actions[0].text


@pytest.mark.parametrize(
    ("state", "event", "match"),
    [
        (H_IDLE, req(src=1), "its own Request"),
        (H_IDLE, offer(dst=2), "dst=2"),
        (r_wresp(), resp(cost=None), "J_ij"),
        (H_IDLE, req(cost=None), "J_ji"),
        (H_IDLE, "Request", "event must be"),
    ],
)
def test_bad_input_is_a_value_error(state, event, match):
    with pytest.raises(ValueError, match=match):
        step(state, event, ProtocolConfig())


def test_bad_config_and_vehicle():
    with pytest.raises(ValueError, match="config"):
        step(H_IDLE, req(), {"variant": "paper"})
    with pytest.raises(ValueError, match="vehicle"):
        initial_state(-1, ProtocolConfig())


def test_initial_state_is_a_hashable_idle_helper():
    s = initial_state(3, ProtocolConfig(variant="hardened"))
    assert (s.vehicle, s.role_state, s.faulty) == (3, "AcceptingRequests", False)
    assert hash(s) == hash(initial_state(3, ProtocolConfig()))
    with pytest.raises(AttributeError):
        s.role_state = "Waiting"  # type: ignore[misc]


def test_best_candidate_is_largest_decrease_and_episode_ids_are_unique():
    config = ProtocolConfig()
    j = r_wresp()
    j, _, _ = step(j, resp(src=1, cost=0.8), config)  # decrease 0.2
    j, _, _ = step(j, resp(src=2, cost=0.3), config)  # decrease 0.7: best
    j, actions, _ = step(j, tmr("response", 1), config)
    offers = [a.message for a in actions if isinstance(a, Send)]
    assert offers == [Offer(0, 2, 0.3, E1)]
    _, actions, _ = step(initial_state(7, config), FAULT, config)
    assert actions[0].message.episode == 7_000_001


@settings(max_examples=60, deadline=None)
@given(
    shift=st.integers(min_value=1, max_value=10**5),
    case=st.sampled_from([c for c in CASES if "P" in c[1] and isinstance(c[3], Received)]),
)
def test_paper_decisions_ignore_episode_ids(shift, case):
    """Relabel the episode of the delivered message: paper must decide the same (no ids)."""
    _, _, start, event, _, path, acts, _ = case
    m = event.message
    fields = {n: getattr(m, n) for n in m.__slots__} | {"episode": m.episode + shift}
    moved = Received(type(m)(**fields), event.cost)
    _, actions, transitions = step(start, moved, ProtocolConfig())
    assert " ".join(t.to_state for t in transitions) == path
    assert _summary(actions) == acts


def _universe(v: int) -> list:
    """Events vehicle ``v`` may get from vehicles 0..2 (episodes 1-2 of each)."""
    out: list = [FAULT, RECOVER, REACHED]
    for s in range(3):
        if s == v:
            continue
        for e in (s * 1_000_000 + 1, s * 1_000_000 + 2):
            out += [req(src=s, e=e), resp(src=s, dst=v, e=e), resp(src=s, dst=v, e=e, cost=1.5)]
            out += [offer(src=s, dst=v, e=e), offer(src=s, dst=v, e=e, cost=0.25)]
            out += [acc(src=s, dst=v, e=e), dec(src=s, dst=v, e=e), conf(src=s, dst=v, e=e)]
    return out


@settings(max_examples=80, deadline=None)
@given(
    variant=st.sampled_from(["paper", "hardened", "robust"]),
    vehicle=st.sampled_from([0, 1]),
    picks=st.lists(st.integers(min_value=0, max_value=10**6), min_size=1, max_size=40),
)
def test_any_event_sequence_keeps_the_machine_consistent(variant, vehicle, picks):
    """Fuzz: never an exception, and a waiting state always has its timer armed."""
    config = ProtocolConfig(variant=variant, exit_on_waypoint=True)
    var = VARIANTS[variant]
    universe = [e for e in _universe(vehicle) if variant != "paper" or "Confirm" not in repr(e)]
    s = initial_state(vehicle, config)
    for p in picks:
        events = universe + [TimerFired(n, t) for n, t in s.timers]
        s, _, transitions = step(s, events[p % len(events)], config)
        for t in transitions:
            assert var.roles[t.from_state] and var.roles[t.to_state]
        timer = var.waiting.get(s.role_state)
        assert timer is None or timer in dict(s.timers), s
        assert s.role_state not in var.transient
        assert s.faulty == (var.roles[s.role_state] == "requester")
