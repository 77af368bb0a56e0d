"""`simulate`: build a world from a scenario, run its processes, return its tables.

The result holds the docs/reading.md 5 tables in memory (pandas DataFrames): one `runs`
row, `events`, `timeseries`, `detector` and `messages`.  Writing them to Parquet is the
job of the layer above (`scenarios.dataset`), so notebooks and tests can simulate
without touching the disk.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa

from desim import agents
from desim.outcomes import monitor_outcomes, run_outcomes
from desim.recording import event_digest
from desim.rng import Streams, run_seed_sequence
from desim.scenario import Scenario
from desim.tables import empty, runs_table
from desim.world import World
from protocol.invariants import MONITORED

__all__ = ["RunResult", "no_help_final_cost", "simulate"]

# Scenario fields already in the run's identity columns.
_IDENTITY = frozenset({"name", "seed", "description"})


@dataclass(frozen=True)
class RunResult:
    """Tables of one run.  ``run`` is the `runs` row as a dict."""

    run: dict
    events: pd.DataFrame
    timeseries: pd.DataFrame
    detector: pd.DataFrame
    messages: pd.DataFrame
    final_positions: np.ndarray

    def tables(self) -> dict[str, pd.DataFrame]:
        return {
            "runs": pd.DataFrame([{k: _flat_value(v) for k, v in self.run.items()}]),
            "events": self.events,
            "timeseries": self.timeseries,
            "detector": self.detector,
            "messages": self.messages,
        }

    def shard(self) -> dict[str, pd.DataFrame | pa.Table]:
        """The tables as a dataset stores them: ``runs`` with the fixed schema
        (:func:`desim.tables.runs_table`), the same as a sweep's."""
        row = {k: _flat_value(v) for k, v in self.run.items()}
        return {**self.tables(), "runs": runs_table([row])}


def _flat_value(value: object) -> object:
    """Nested parameters (tables, lists of tables) as JSON text, as a sweep stores them."""
    if isinstance(value, dict) or (
        isinstance(value, list | tuple) and any(isinstance(x, dict | list) for x in value)
    ):
        return json.dumps(value, sort_keys=True, default=str)
    return value


def build_world(
    scenario: Scenario, seq: np.random.SeedSequence, run_id: int = 0, help_enabled: bool = True
) -> World:
    """A world with every process of the run started, in vehicle id order."""
    needs_channel = scenario.sensing.knowledge == "beacons" or (help_enabled and scenario.help)
    world = World(scenario, Streams(seq), run_id=run_id, network=needs_channel)
    env = world.env
    ph = agents.phases(world)
    env.process(agents.fault_process(env, world))
    for i in range(world.n):
        env.process(agents.sensing_process(env, world, i, float(ph[i])))
    if world.channel is not None:
        from desim.radio import start_radio

        start_radio(env, world, ph, help_enabled=help_enabled and scenario.help)
    if scenario.recording.timeseries:
        env.process(agents.sampler_process(env, world))
    return world


def simulate(
    scenario: Scenario,
    seed: int | None = None,
    *,
    run_id: int = 0,
    seed_sequence: np.random.SeedSequence | None = None,
    baseline: bool = True,
    help_enabled: bool = True,
) -> RunResult:
    """Run one scenario to its duration.

    Parameters
    ----------
    scenario : the validated configuration.
    seed : overrides ``scenario.seed``; ignored when ``seed_sequence`` is given (sweeps
        pass run r's ``SeedSequence(root, spawn_key=(r,))``).
    baseline : when the help protocol is on, also run the same seed with it off and
        report ``no_help_final_cost`` (docs/reading.md 5).
    help_enabled : False runs the no-help baseline itself.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(
            f"scenario must be a desim.scenario.Scenario, got {type(scenario).__name__}"
        )
    seed = scenario.seed if seed is None else seed
    seq = seed_sequence if seed_sequence is not None else run_seed_sequence(seed)
    t0 = time.perf_counter()
    world = build_world(scenario, seq, run_id=run_id, help_enabled=help_enabled)
    initial_cost = float(world.tessellation().total_cost)
    world.env.run(until=scenario.timing.duration)
    if world.monitor is not None:
        for v in world.monitor.finish(scenario.timing.duration):
            world.record_violation(v)
    final_cost = float(world.tessellation().total_cost)
    frames = world.rec.frames()
    messages = (
        world.channel.records_frame() if world.channel is not None else _empty_messages(run_id)
    )
    digest = event_digest(frames["events"], world.pos)
    run = {
        "run_id": run_id,
        "seed": int(seed),
        "status": "ok",
        "scenario": scenario.name,
        "n_vehicles": world.n,
        "help": bool(help_enabled and scenario.help),
        "initial_cost": initial_cost,
        "final_cost": final_cost,
    }
    run.update(run_outcomes(world, frames["events"], messages, frames["detector"]))
    run.update(monitor_outcomes(world.monitor))
    if any(run[f"violations_{p}"] for p in MONITORED):
        run["status"] = "violation"
    oracle = scenario.sensing.knowledge == "oracle"
    if baseline and help_enabled and scenario.help and oracle and world.waypoints_set == 0:
        # The protocol never redirected a vehicle, and (with oracle knowledge, where no
        # beacon shares the channel's random stream) it touches the physical world only
        # through waypoints: the no-help run of this seed is this very trajectory.
        run["no_help_final_cost"] = final_cost
    elif baseline and help_enabled and scenario.help:
        run["no_help_final_cost"] = no_help_final_cost(scenario, seq, run_id)
    else:
        run["no_help_final_cost"] = final_cost if not (help_enabled and scenario.help) else np.nan
    run["event_digest"] = digest
    run["n_events"] = len(frames["events"])
    run["wall_s"] = time.perf_counter() - t0
    run["error"] = None
    # Flattened parameters under their dotted names (docs/reading.md 5: `network.loss`, ...).
    run.update({k: v for k, v in scenario.flat().items() if k not in _IDENTITY})
    return RunResult(
        run=run,
        events=frames["events"],
        timeseries=frames["timeseries"],
        detector=frames["detector"],
        messages=messages,
        final_positions=world.pos.copy(),
    )


def no_help_final_cost(scenario: Scenario, seq: np.random.SeedSequence, run_id: int = 0) -> float:
    """Final cost of the run with the help protocol off: the baseline of docs/reading.md 5.

    Only the cost is kept, so the run records no timeseries or detector rows and builds no
    tables: observing the world does not move it (motion is stepped on demand, and
    recording draws no random numbers), so this equals ``simulate(...,
    help_enabled=False).run["final_cost"]`` at a fraction of the work.
    """
    quiet = scenario.recording.model_copy(update={"timeseries": False, "detector": False})
    world = build_world(
        scenario.model_copy(update={"recording": quiet}), seq, run_id=run_id, help_enabled=False
    )
    world.env.run(until=scenario.timing.duration)
    return float(world.tessellation().total_cost)


_EMPTY_MESSAGES = empty("messages")


def _empty_messages(run_id: int) -> pd.DataFrame:
    return _EMPTY_MESSAGES.copy()  # building it from Series took 7 ms a run
