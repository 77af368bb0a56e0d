"""protocol.messages: value objects validated at construction, hashable, labelled."""

from __future__ import annotations

import pytest

from protocol.messages import (
    EPISODE_STRIDE,
    Accept,
    Confirm,
    Decline,
    FaultDetected,
    Offer,
    Received,
    RecoveryDetected,
    Request,
    Response,
    TimerFired,
    WaypointReached,
    episode_label,
    event_kind,
)


def test_messages_are_frozen_hashable_values():
    a, b = Request(0, (0.5, 0.5), 1), Request(0, (0.5, 0.5), 1)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    with pytest.raises(AttributeError):
        a.src = 1  # type: ignore[misc]
    assert Request(0, (0.5, 0.5), 1, window=2.0) != a  # the window is part of the value


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: Request(-1, (0.5, 0.5), 1), "Request.src"),
        (lambda: Request(True, (0.5, 0.5), 1), "Request.src"),  # a bool is not an id
        (lambda: Request(0, (0.5, float("nan")), 1), "Request.p_star"),
        (lambda: Request(0, [0.5, 0.5], 1), "Request.p_star"),  # a tuple, hashable
        (lambda: Request(0, (0.5, 0.5), -1), "episode"),
        (lambda: Request(0, (0.5, 0.5), 1, window=0.0), "Request.window"),
        (lambda: Response(1, 0, float("inf"), 1), "Response.j_ji"),
        (lambda: Offer(0, 1, "1.0", 1), "Offer.j_ij"),
        (lambda: Accept(1, -2, 1), "Accept.dst"),
        (lambda: Decline(1, 0, 1.5), "episode"),
        (lambda: Confirm(0, 1, None), "episode"),
    ],
)
def test_bad_fields_raise_one_line_naming_the_field_and_value(build, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")) as err:
        build()
    assert "\n" not in str(err.value) and "got" in str(err.value)


def test_received_carries_only_protocol_messages_and_events_have_kinds():
    assert event_kind(FaultDetected((0.5, 0.5))) == "FaultDetected"
    assert event_kind(RecoveryDetected()) == "RecoveryDetected"
    assert event_kind(WaypointReached()) == "WaypointReached"
    assert event_kind(Received(Offer(0, 1, 0.5, 1), None)) == "Offer"
    assert event_kind(TimerFired("reply", 3)) == "timeout:reply"
    with pytest.raises(ValueError):
        Received("Offer", None)  # type: ignore[arg-type]


def test_episode_labels_name_the_requester_and_its_counter():
    assert episode_label(3 * EPISODE_STRIDE + 2) == "e3.2"
    assert episode_label(None) == "e-"
