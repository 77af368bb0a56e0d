"""A planted run-time failure for the tests of error rows.

Validation refuses every scenario known to fail inside ``simulate`` (docs/architecture.md
section 2), so the error path (an error row, its replay command, its reproduction) is
exercised with a planted failure: a run whose ``fleet.margin`` is :data:`FAILING_MARGIN`
raises in ``simulate``.  In-process engines only (``workers=0``): a spawned worker
imports the real engine.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

import desim.engine
import scenarios.replay

#: A valid margin that marks a run to fail (what a spec's factor sets).
FAILING_MARGIN = 0.061
PLANTED = "planted failure: fleet.margin=0.061"


@pytest.fixture(scope="session", autouse=True)
def planted_failure() -> Iterator[None]:
    real = desim.engine.simulate

    def simulate(scenario, *args, **kwargs):
        if scenario.fleet.margin == FAILING_MARGIN:
            raise ValueError(PLANTED)
        return real(scenario, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(desim.engine, "simulate", simulate)
        mp.setattr(scenarios.replay, "simulate", simulate)
        yield
