"""Shrink a run that violated a protocol invariant to a minimal counterexample.

Faults and network events are data (docs/reading.md 3.6), so a violating run can be reduced like
a failing test input: :func:`shrink` re-simulates candidate scenarios with the stored
run's own seed sequence and keeps a candidate iff it still violates **the same
property** (``runs.violations_<property> > 0``, a run that raises counts as not
violating).  The passes, each repeated until nothing changes:

1. *duration*: stop just after the first violation (every later candidate is cheaper);
2. *elements*: delta debugging (Zeller's ddmin) over the list of faults, partitions and
   outages together, so a fault is dropped if the violation does not need it;
3. *numbers*: fleet size down (the highest-numbered vehicles first, with the elements
   naming them), loss, duplication and noise to 0, burst loss off, latency and timeouts
   rounded, fault and window times rounded to 0.1 s.

The result is written as a self-contained pytest file under ``tests/regressions/`` by
:func:`scenarios.regression.write_regression_test`.

One concept: the oracle, the passes and the stored-run entry point of one shrinker.
"""

from __future__ import annotations

import builtins
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from desim.engine import simulate
from desim.scenario import Scenario
from protocol.invariants import MONITORED
from scenarios.loader import load_dict
from scenarios.replay import ReplayError, load_run

__all__ = [
    "ShrinkError",
    "ShrinkResult",
    "Size",
    "shrink",
    "shrink_scenario",
    "violates",
]

#: Elements delta debugging removes: (section, dotted location in the scenario table).
_ELEMENTS = (("fault", ("faults",)), ("partition", ("network", "partitions")),
             ("outage", ("network", "outages")))  # fmt: skip


class ShrinkError(ReplayError):
    """Bad shrink input (not a dataset, unknown run, no violation): one line, exit 2."""


@dataclass(frozen=True)
class Size:
    """How big a scenario is, for before/after reports."""

    faults: int
    partitions: int
    outages: int
    vehicles: int
    duration: float
    loss: float
    duplication: float
    burst: bool

    @property
    def elements(self) -> int:
        return self.faults + self.partitions + self.outages

    def __str__(self) -> str:
        return (
            f"{self.faults} faults, {self.partitions} partitions, {self.outages} outages, "
            f"{self.vehicles} vehicles, {self.duration:g} s, loss {self.loss:.3g}, "
            f"duplication {self.duplication:.3g}, burst {'on' if self.burst else 'off'}"
        )

    @classmethod
    def of(cls, scenario: Scenario) -> Size:
        net = scenario.network
        return cls(
            len(scenario.faults), len(net.partitions), len(net.outages), scenario.fleet.size,
            float(scenario.timing.duration), float(net.loss), float(net.duplication),
            net.burst is not None,
        )  # fmt: skip


@dataclass(frozen=True)
class ShrinkResult:
    """A shrunk counterexample.

    Attributes
    ----------
    property : the invariant the run violates (one of ``protocol.invariants.MONITORED``).
    original, shrunk : the scenarios before and after.
    root_seed, run_index : the seed sequence ``SeedSequence(root_seed, spawn_key=(run_index,))``
        (``run_index`` None: ``SeedSequence(root_seed)``, a ``desim run`` directory).
    simulations : candidate runs simulated while shrinking.
    violations : the ``violation`` events of the shrunk run (canonical lines).
    trace : the protocol events (transitions, faults, detections) up to the first violation.
    label : where the run came from (dataset directory name), for the regression file name.
    """

    property: str
    original: Scenario
    shrunk: Scenario
    root_seed: int
    run_index: int | None
    run_id: int
    simulations: int
    violations: tuple[str, ...]
    trace: tuple[str, ...]
    label: str = "run"

    @builtins.property  # the field `property` shadows the name here
    def before(self) -> Size:
        return Size.of(self.original)

    @builtins.property  # the field `property` shadows the name here
    def after(self) -> Size:
        return Size.of(self.shrunk)

    @builtins.property  # the field `property` shadows the name here
    def seed_sequence(self) -> np.random.SeedSequence:
        if self.run_index is None:
            return np.random.SeedSequence(self.root_seed)
        return np.random.SeedSequence(self.root_seed, spawn_key=(self.run_index,))


def _run(scenario: Scenario, seq: np.random.SeedSequence, run_id: int):
    return simulate(scenario, run_id=run_id, seed_sequence=seq, baseline=False)


def violates(scenario: Scenario, prop: str, seq: np.random.SeedSequence, run_id: int = 0) -> bool:
    """Whether ``scenario`` run with ``seq`` violates ``prop`` (an exception counts as no)."""
    try:
        return int(_run(scenario, seq, run_id).run.get(f"violations_{prop}", 0) or 0) > 0
    except Exception:  # a candidate that crashes is not a counterexample
        return False


def _ddmin(items: list[Any], test: Callable[[list[Any]], bool]) -> list[Any]:
    """Zeller's ddmin: a 1-minimal sublist of ``items`` for which ``test`` holds."""
    n = 2
    while len(items) >= 2:
        chunk = math.ceil(len(items) / n)
        subsets = [items[k : k + chunk] for k in range(0, len(items), chunk)]
        reduced = False
        for k, sub in enumerate(subsets):
            complement = [x for j, s in enumerate(subsets) if j != k for x in s]
            if test(sub):
                items, n, reduced = sub, 2, True
                break
            if n > 2 and test(complement):
                items, n, reduced = complement, max(n - 1, 2), True
                break
        if not reduced:
            if n >= len(items):
                break
            n = min(len(items), 2 * n)
    if len(items) == 1 and test([]):
        return []
    return items


def _get(data: dict[str, Any], path: tuple[str, ...]) -> list[Any]:
    node: Any = data
    for part in path:
        node = node.get(part, {}) if isinstance(node, dict) else {}
    return list(node) if isinstance(node, list) else []


def _with_elements(data: dict[str, Any], elements: list[tuple[str, Any]]) -> dict[str, Any]:
    out = json.loads(json.dumps(data))
    for kind, path in _ELEMENTS:
        items = [e for k, e in elements if k == kind]
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = items
    return out


def _drop_vehicles(data: dict[str, Any], n: int) -> dict[str, Any] | None:
    """``data`` with vehicles ``n..`` removed (and the elements naming them), or None."""
    out = json.loads(json.dumps(data))
    fleet = out["fleet"]
    if fleet.get("placement") == "random":
        fleet["count"] = n
    elif fleet.get("positions"):
        fleet["positions"] = fleet["positions"][:n]
        fleet["count"] = None
        if fleet.get("headings"):
            fleet["headings"] = fleet["headings"][:n]
    else:
        return None
    out["faults"] = [f for f in out.get("faults", []) if f["vehicle"] < n]
    net = out.setdefault("network", {})
    net["outages"] = [o for o in net.get("outages", []) if o["vehicle"] < n]
    parts = []
    for p in net.get("partitions", []):
        groups = [[v for v in g if v < n] for g in p["groups"]]
        groups = [g for g in groups if g]
        if groups:
            parts.append({**p, "groups": groups})
    net["partitions"] = parts
    net["links"] = [x for x in net.get("links", []) if x["src"] < n and x["dst"] < n]
    return out


def _round_times(data: dict[str, Any], step: float = 0.1) -> dict[str, Any]:
    out = json.loads(json.dumps(data))

    def rnd(x: float | None) -> float | None:
        return None if x is None else round(round(x / step) * step, 6)

    for f in out.get("faults", []):
        f["start"], f["end"] = rnd(f["start"]), rnd(f.get("end"))
        if f["end"] is not None and f["end"] <= f["start"]:
            f["end"] = round(f["start"] + step, 6)
    for w in [*out["network"].get("partitions", []), *out["network"].get("outages", [])]:
        w["start"], w["end"] = rnd(w["start"]), rnd(w["end"])
        if w["end"] <= w["start"]:
            w["end"] = round(w["start"] + step, 6)
    return out


def _round_numbers(data: dict[str, Any]) -> dict[str, Any]:
    """Timeouts and latency parameters to 2 significant digits (readability)."""
    out = json.loads(json.dumps(data))

    def sig2(x: Any) -> Any:
        return float(f"{x:.2g}") if isinstance(x, float) and x > 0 else x

    for key, value in out.get("protocol", {}).items():
        out["protocol"][key] = sig2(value)
    lat = out["network"].get("latency", {})
    for key, value in lat.items():
        lat[key] = sig2(value)
    return out


class _Oracle:
    """Memoized "still violates" test over scenario tables."""

    def __init__(self, prop: str, seq_args: tuple[int, int | None], run_id: int, limit: int):
        self.prop, self.seq_args, self.run_id, self.limit = prop, seq_args, run_id, limit
        self.calls = 0
        self._memo: dict[str, bool] = {}

    def seq(self) -> np.random.SeedSequence:
        root, index = self.seq_args
        if index is None:
            return np.random.SeedSequence(root)
        return np.random.SeedSequence(root, spawn_key=(index,))

    def __call__(self, data: dict[str, Any] | None) -> bool:
        if data is None:
            return False
        key = json.dumps(data, sort_keys=True)
        if key not in self._memo:
            if self.calls >= self.limit:
                return False  # budget spent: keep what we have
            self.calls += 1
            try:
                sc = load_dict(data, "shrink candidate")
            except Exception:  # an invalid candidate is simply rejected
                self._memo[key] = False
            else:
                self._memo[key] = violates(sc, self.prop, self.seq(), self.run_id)
        return self._memo[key]


def shrink_scenario(
    scenario: Scenario,
    prop: str,
    root_seed: int,
    run_index: int | None = None,
    *,
    run_id: int = 0,
    max_simulations: int = 400,
    label: str = "run",
) -> ShrinkResult:
    """Shrink ``scenario`` (which violates ``prop`` under its seed sequence); see module doc.

    Parameters
    ----------
    scenario : a scenario that violates ``prop``.
    prop : one of ``protocol.invariants.MONITORED``.
    root_seed, run_index : the seed sequence (``SeedSequence(root_seed, spawn_key=(run_index,))``).
    max_simulations : budget of candidate runs (the passes stop early when it is spent).

    Raises
    ------
    ShrinkError : ``prop`` unknown, or ``scenario`` does not violate it.
    """
    if prop not in MONITORED:
        raise ShrinkError(f"property must be one of {', '.join(MONITORED)}, got {prop!r}")
    if not isinstance(max_simulations, int) or max_simulations < 1:
        raise ShrinkError(f"max_simulations must be a positive integer, got {max_simulations!r}")
    oracle = _Oracle(prop, (int(root_seed), run_index), run_id, max_simulations)
    # Recording does not feed the dynamics; off, every candidate is cheaper.
    data = scenario.model_dump(mode="json")
    data["recording"] = {**data["recording"], "timeseries": False, "detector": False,
                         "messages": False}  # fmt: skip
    if not oracle(data):
        raise ShrinkError(f"the run does not violate {prop} when re-simulated (nothing to shrink)")

    def first_violation(d: dict[str, Any]) -> float:
        ev = _run(load_dict(d, "shrink"), oracle.seq(), run_id).events
        hit = ev[(ev["kind"] == "violation") & (ev["trigger"] == prop)]
        return float(hit["t"].min())

    changed = True
    while changed:
        before = json.dumps(data, sort_keys=True)
        # 1. duration: just past the first violation.
        t_v = first_violation(data)
        for dur in (math.ceil(t_v + 0.5), math.ceil(t_v * 1.2 + 1.0)):
            if dur < data["timing"]["duration"]:
                cand = {**data, "timing": {**data["timing"], "duration": float(dur)}}
                if oracle(cand):
                    data = cand
                    break
        # 2. elements: ddmin over faults, partitions and outages together.
        elements = [(k, e) for k, path in _ELEMENTS for e in _get(data, path)]
        if elements:

            def holds(sub: list[Any], d: dict[str, Any] = data) -> bool:
                return oracle(_with_elements(d, sub))

            kept = _ddmin(elements, holds)
            data = _with_elements(data, kept)
        # 3. numbers.
        n = Scenario.model_validate(data).fleet.size
        for m in range(2, n):
            dropped = _drop_vehicles(data, m)
            if dropped is not None and oracle(dropped):
                data = dropped
                break
        net = data["network"]
        for key, zero in (("loss", 0.0), ("duplication", 0.0), ("burst", None)):
            if net.get(key) not in (zero, None) or (key == "burst" and net.get(key)):
                cand = {**data, "network": {**net, key: zero}}
                if oracle(cand):
                    data, net = cand, cand["network"]
        if data["sensing"].get("noise_sigma"):
            cand = {**data, "sensing": {**data["sensing"], "noise_sigma": 0.0}}
            if oracle(cand):
                data = cand
        for simplify in (_round_times, _round_numbers):
            cand = simplify(data)
            if cand != data and oracle(cand):
                data = cand
        changed = json.dumps(data, sort_keys=True) != before and oracle.calls < max_simulations
    data["name"] = f"shrunk-{label}-run{run_id}"
    data["description"] = f"{prop} ({data['protocol']['variant']}), shrunk by desim shrink"
    shrunk = load_dict(data, "shrunk")
    result = _run(shrunk, oracle.seq(), run_id)
    violations, trace = _evidence(result.events, prop)
    return ShrinkResult(prop, scenario, shrunk, int(root_seed), run_index, run_id,
                        oracle.calls, violations, trace, label)  # fmt: skip


def _evidence(events: pd.DataFrame, prop: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Violation lines of ``prop`` and the protocol events up to the first one."""

    def line(r: Any) -> str:
        parts = [f"t={r.t:.3f}", f"v{r.vehicle}", str(r.kind)]
        if isinstance(r.from_state, str):
            parts.append(f"{r.from_state}->{r.to_state}")
        for name in ("trigger", "episode", "peer", "detail"):
            value = getattr(r, name)
            if not pd.isna(value):
                parts.append(f"{name}={value}")
        return " ".join(parts)

    ev = events[events["kind"] != "goal_changed"]
    hit = ev[(ev["kind"] == "violation") & (ev["trigger"] == prop)]
    t_v = float(hit["t"].min()) if len(hit) else math.inf
    before = ev[(ev["t"] <= t_v) & (ev["kind"] != "violation")]
    return (tuple(line(r) for r in hit.itertuples()),
            tuple(line(r) for r in before.itertuples()))  # fmt: skip


def shrink(
    directory: str | Path,
    run_id: int,
    *,
    prop: str | None = None,
    max_simulations: int = 400,
) -> ShrinkResult:
    """Shrink stored run ``run_id`` of a dataset (sweep or ``desim run`` directory).

    ``prop`` defaults to the property of the run's first violation event.

    Raises
    ------
    ShrinkError : not a dataset, unknown or unfinished run, or a run without violation.
    """
    try:
        stored = load_run(directory, run_id)
    except ShrinkError:
        raise
    except ReplayError as exc:
        raise ShrinkError(str(exc)) from None
    row = stored.row
    hit = [p for p in MONITORED if int(_num(row.get(f"violations_{p}"))) > 0]
    if not hit:
        raise ShrinkError(
            f"{directory}: run_id={run_id} has no invariant violation "
            f"(status {row.get('status')!r}): nothing to shrink"
        )
    if prop is None:
        ev = stored.events
        if ev is not None and len(ev[ev["kind"] == "violation"]):
            prop = str(ev[ev["kind"] == "violation"].sort_values("seq")["trigger"].iloc[0])
        else:
            prop = hit[0]
    elif prop not in hit:
        raise ShrinkError(f"--property {prop!r}: run_id={run_id} violates only {', '.join(hit)}")
    key = stored.seed_sequence.spawn_key
    index = int(key[0]) if key else None
    label = re.sub(r"\W+", "_", Path(directory).resolve().name).strip("_").lower() or "run"
    return shrink_scenario(stored.scenario, prop, stored.seed, index, run_id=run_id,
                           max_simulations=max_simulations, label=label)  # fmt: skip


def _num(x: Any) -> float:
    try:
        return 0.0 if x is None or pd.isna(x) else float(x)
    except (TypeError, ValueError):
        return 0.0
