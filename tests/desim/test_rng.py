"""desim.rng: named streams with stable ids, independent of the order they are asked for."""

from __future__ import annotations

import numpy as np
import pytest

from desim.rng import STREAM_IDS, Streams, run_seed_sequence


def test_a_stream_does_not_depend_on_which_others_were_drawn_first():
    a = Streams(np.random.SeedSequence(7))
    a.get("network").random(1000)  # another consumer draws a lot first
    a.get("vehicle", 3).random(10)
    b = Streams(np.random.SeedSequence(7))
    assert a.get("phase").random() == b.get("phase").random()
    assert a.get("vehicle", 2).random() == b.get("vehicle", 2).random()


def test_streams_are_cached_distinct_and_keyed_by_stable_ids():
    s = Streams(np.random.SeedSequence(7))
    assert s.get("network") is s.get("network")
    draws = {name: Streams(np.random.SeedSequence(7)).get(name).random() for name in STREAM_IDS}
    assert len(set(draws.values())) == len(STREAM_IDS)
    # the ids are part of every stored run's draws: append only
    assert STREAM_IDS["initial"] == 0 and STREAM_IDS["network"] == 2
    assert STREAM_IDS["vehicle"] == 1000
    with pytest.raises(ValueError, match="unknown random stream 'nosie'"):
        s.get("nosie")


def test_run_seed_sequences_are_a_sweeps_children():
    assert run_seed_sequence(5).entropy == 5 and run_seed_sequence(5).spawn_key == ()
    child = run_seed_sequence(5, 12)
    assert child.spawn_key == (12,)
    assert Streams(child).get("initial").random() != Streams(run_seed_sequence(5, 13)).get(
        "initial").random()  # fmt: skip
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="seed must be a non-negative integer"):
            run_seed_sequence(bad)  # type: ignore[arg-type]
