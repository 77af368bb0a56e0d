"""The CLI's variant names are the protocol's (spelt out there for a fast start-up)."""

from protocol.fsm import VARIANTS
from scenarios.cli import VARIANT_NAMES


def test_the_cli_offers_exactly_the_protocol_variants():
    assert VARIANT_NAMES == tuple(VARIANTS)
