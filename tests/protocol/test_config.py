"""protocol.config: the help protocol's validated configuration (seed IV and VI.A.2).

Timeouts are positive finite seconds, each timer of the machine has one, the variant is
one of the registered tables, and the model is frozen and forbids unknown keys, so a
bad value is a ValidationError naming its field.
"""

from __future__ import annotations

import math
import typing

import pytest
from pydantic import ValidationError

from protocol.config import ProtocolConfig
from protocol.fsm import VARIANTS
from protocol.machine import TIMERS

TIMEOUT_FIELDS = [
    name for name, field in ProtocolConfig.model_fields.items() if field.annotation is float
]


def test_the_variant_choices_are_the_registered_tables():
    """docs/architecture.md section 7: a new variant is a table in VARIANTS and a name in
    ProtocolConfig.variant's Literal; the two lists must be one."""
    choices = typing.get_args(ProtocolConfig.model_fields["variant"].annotation)
    assert set(choices) == set(VARIANTS)
    for name in choices:
        assert ProtocolConfig(variant=name).variant == name


def test_every_machine_timer_has_its_own_configured_delay():
    """Each timer the machine can arm reads its own field: give every timeout field a
    distinct value, and the timers' delays are distinct values among them."""
    values = {name: float(k + 1) for k, name in enumerate(TIMEOUT_FIELDS)}
    cfg = ProtocolConfig(**values)
    delays = {t: cfg.timer_delay(t) for t in TIMERS}
    assert all(d > 0 for d in delays.values())
    assert len(set(delays.values())) == len(TIMERS)  # no two timers share a field
    assert set(delays.values()) <= set(values.values())
    # the seed's fixed MovingToWaypoint wait (10 s, VI.A.2) is the waypoint timer's
    assert ProtocolConfig().timer_delay("waypoint") == 10.0
    assert cfg.timer_delay("waypoint") == cfg.waypoint_timeout
    assert cfg.timer_delay("rerequest") == cfg.rerequest_delay
    assert cfg.timer_delay("poll") == cfg.poll_interval


def test_an_unknown_timer_name_is_an_error_listing_the_known_ones():
    with pytest.raises(ValueError, match=r"timer name must be one of \[.*'waypoint'.*\], got 'x'"):
        ProtocolConfig().timer_delay("x")


@pytest.mark.parametrize("field", TIMEOUT_FIELDS)
@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, "soon"])
def test_each_timeout_must_be_a_positive_finite_time(field, bad):
    with pytest.raises(ValidationError) as err:
        ProtocolConfig(**{field: bad})
    assert [e["loc"] for e in err.value.errors()] == [(field,)]
    assert field in str(err.value)


@pytest.mark.parametrize(
    ("field", "bad"),
    [("variant", "seed"), ("exit_on_waypoint", "perhaps"), ("adaptive_timeouts", "auto")],
)
def test_each_bad_choice_is_an_error_naming_its_field(field, bad):
    with pytest.raises(ValidationError) as err:
        ProtocolConfig(**{field: bad})
    assert [e["loc"] for e in err.value.errors()] == [(field,)]


def test_unknown_keys_are_errors_and_the_model_is_frozen():
    with pytest.raises(ValidationError) as err:
        ProtocolConfig(reply_timout=1.0)  # type: ignore[call-arg]
    assert err.value.errors()[0]["type"] == "extra_forbidden"
    assert "reply_timout" in str(err.value)
    cfg = ProtocolConfig()
    with pytest.raises(ValidationError, match="frozen"):
        cfg.reply_timeout = 3.0  # type: ignore[misc]


def test_equal_rto_bounds_are_allowed():
    cfg = ProtocolConfig(rto_min=0.5, rto_max=0.5)
    assert cfg.rto_min == cfg.rto_max == 0.5


def test_the_config_round_trips_through_json():
    cfg = ProtocolConfig(variant="robust", reply_timeout=0.25, exit_on_waypoint=True,
                         adaptive_timeouts=False, rto_min=0.1, rto_max=4.0)  # fmt: skip
    again = ProtocolConfig.model_validate_json(cfg.model_dump_json())
    assert again == cfg and hash(again) == hash(cfg)
    assert not again.adaptive  # the explicit choice survives, over robust's default
