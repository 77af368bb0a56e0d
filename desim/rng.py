"""Named, independent random streams derived from one run seed (docs/reading.md 4).

A run's randomness comes from one :class:`numpy.random.SeedSequence`.  Every concern
(initial positions, fault draws, the network, measurement noise, each vehicle) gets its
own child stream whose key is a *stable* small integer from :data:`STREAM_IDS`, never
``hash()`` of a name (salted per process) and never the wall clock.  Adding a consumer to
one stream therefore cannot shift the draws of another, and a sweep's run ``r`` is
``SeedSequence(root, spawn_key=(r,))`` so runs are independent and individually replayable.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STREAM_IDS", "Streams", "run_seed_sequence"]

#: Stable stream identifiers.  Append only: changing a number changes every run's draws.
STREAM_IDS: dict[str, int] = {
    "initial": 0,
    "faults": 1,
    "network": 2,
    "noise": 3,
    "phase": 4,
    "protocol": 5,
    "swarm": 6,  # sweep plan-time draws (random factors, swarm features)
    "vehicle": 1000,  # vehicle i uses 1000 + i
}


def run_seed_sequence(seed: int, run_index: int | None = None) -> np.random.SeedSequence:
    """The seed sequence of one run: ``SeedSequence(seed)`` or, in a sweep, run ``r``'s child."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if run_index is None:
        return np.random.SeedSequence(int(seed))
    return np.random.SeedSequence(int(seed), spawn_key=(int(run_index),))


class Streams:
    """Factory of the named generators of one run.

    >>> a = Streams(np.random.SeedSequence(7)).get("noise").random()
    >>> a == Streams(np.random.SeedSequence(7)).get("noise").random()
    True
    """

    def __init__(self, seq: np.random.SeedSequence) -> None:
        self._seq = seq
        self._cache: dict[tuple[int, ...], np.random.Generator] = {}

    def get(self, name: str, index: int = 0) -> np.random.Generator:
        """The generator of stream ``name`` (and vehicle ``index`` for ``"vehicle"``)."""
        if name not in STREAM_IDS:
            raise ValueError(f"unknown random stream {name!r}; known: {sorted(STREAM_IDS)}")
        key = (STREAM_IDS[name] + (index if name == "vehicle" else 0),)
        gen = self._cache.get(key)
        if gen is None:
            child = np.random.SeedSequence(
                self._seq.entropy, spawn_key=tuple(self._seq.spawn_key) + key
            )
            gen = np.random.Generator(np.random.PCG64(child))
            self._cache[key] = gen
        return gen
