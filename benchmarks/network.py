"""Per-message cost of Channel.send + delivery + receive vs a bare SimPy Store.

Run from the repository root: ``python -m benchmarks.network [--messages 20000] [--repeats 7]``.

Every variant pushes the same number of messages through one producer process (one
message per ``dt`` of simulated time) and one consumer process, so the producer's pacing
timeout is in all of them; the figure is wall time / messages.  Baselines are measured in
the same run, and the script prints medians and ratios against ``bare put/get``:

- ``bare put/get``: ``store.put(x)``; consumer ``yield store.get()``;
- ``bare get|timeout``: same, consumer waits with the naive ``get() | timeout(t)``
  (the buggy idiom :func:`desim.channel.receive` replaces; shown for its cost only);
- ``channel + get``: :meth:`Channel.send`, consumer ``yield inbox.get()``;
- ``channel + receive``: :meth:`Channel.send`, consumer ``yield from receive(...)``
  (the path the agents use; target: within 2x of ``bare put/get``);
- ``channel lossy+dup``: as above with loss 0.1 and duplication 0.1;
- ``channel, plain inbox``: as ``channel + receive`` but the inbox is a plain Store, so
  ``receive`` arms one Timeout per call instead of the inbox's reusable timer;
- ``broadcast n=10 range``: broadcasts among 10 vehicles (range 0.6, 5% loss and
  duplication), ten readers; cost per record.

A second table compares the two ways of scheduling a delivery: one ``env.timeout`` with
a callback (what the channel does) against one process per message.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import simpy

from desim.channel import Channel, receive
from desim.network import NetworkConfig

DT = 0.001  # simulated send period (s); latency ~0.01 s, so ~10 messages are in flight
WAIT = 0.5  # receive timeout (s)


def _run(setup: Callable[[simpy.Environment], None], messages: int) -> float:
    env = simpy.Environment()
    setup(env)
    t0 = time.perf_counter()
    env.run()
    return (time.perf_counter() - t0) / messages * 1e6


def bare(messages: int) -> float:
    def setup(env: simpy.Environment) -> None:
        store = simpy.Store(env)

        def producer():
            for i in range(messages):
                store.put(i)
                yield env.timeout(DT)

        def consumer():
            for _ in range(messages):
                yield store.get()

        env.process(producer())
        env.process(consumer())

    return _run(setup, messages)


def bare_condition(messages: int) -> float:
    def setup(env: simpy.Environment) -> None:
        store = simpy.Store(env)

        def producer():
            for i in range(messages):
                store.put(i)
                yield env.timeout(DT)

        def consumer():
            for _ in range(messages):
                get = store.get()
                yield get | env.timeout(WAIT)

        env.process(producer())
        env.process(consumer())

    return _run(setup, messages)


def channel(
    messages: int,
    use_receive: bool,
    config: NetworkConfig | None = None,
    plain_inbox: bool = False,
) -> float:
    cfg = config or NetworkConfig()

    def setup(env: simpy.Environment) -> None:
        ch = Channel(env, cfg, np.random.default_rng(0), 2)
        if plain_inbox:  # a plain Store: receive() falls back to one Timeout per call
            ch.inboxes = [simpy.Store(env) for _ in range(2)]
        inbox = ch.inboxes[1]

        def producer():
            for i in range(messages):
                ch.send(0, 1, i)
                yield env.timeout(DT)

        def consumer_get():
            while True:
                yield inbox.get()

        def consumer_receive():
            while True:
                msg = yield from receive(env, inbox, WAIT)
                if msg is None and env.now > messages * DT + 1.0:
                    return

        env.process(producer())
        env.process(consumer_receive() if use_receive else consumer_get())

    return _run(setup, messages)


def broadcast(messages: int, n: int = 10) -> float:
    """Per *record*: broadcasts among 10 vehicles with a range, every inbox read."""
    cfg = NetworkConfig(range=0.6, duplication=0.05, loss=0.05)
    pos = np.random.default_rng(1).random((n, 2))

    def setup(env: simpy.Environment) -> None:
        ch = Channel(env, cfg, np.random.default_rng(0), n, positions=lambda: pos)
        rounds = messages // (n - 1)

        def producer():
            for k in range(rounds):
                ch.broadcast(k % n, k)
                yield env.timeout(DT)

        def consumer(i: int):
            while True:
                msg = yield from receive(env, ch.inboxes[i], WAIT)
                if msg is None and env.now > rounds * DT + 1.0:
                    return

        env.process(producer())
        for i in range(n):
            env.process(consumer(i))

    return _run(setup, messages)


def schedule_timeout(messages: int) -> float:
    def setup(env: simpy.Environment) -> None:
        store = simpy.Store(env)

        def deliver(event: simpy.Event) -> None:
            store.put(event.value)

        for i in range(messages):
            env.timeout(0.01 + i * 1e-6, i).callbacks.append(deliver)

    return _run(setup, messages)


def schedule_process(messages: int) -> float:
    def setup(env: simpy.Environment) -> None:
        store = simpy.Store(env)

        def deliver(delay: float, item: int):
            yield env.timeout(delay)
            store.put(item)

        for i in range(messages):
            env.process(deliver(0.01 + i * 1e-6, i))

    return _run(setup, messages)


def _table(title: str, variants: dict[str, Callable[[], float]], repeats: int) -> None:
    samples: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(repeats):  # interleave variants so drift hits all of them alike
        for name, fn in variants.items():
            samples[name].append(fn())
    medians = {k: statistics.median(v) for k, v in samples.items()}
    base_name = next(iter(variants))
    print(f"\n{title}")
    print(f"{'variant':<22}{'median us/msg':>15}{'ratio':>9}")
    for name, m in medians.items():
        print(f"{name:<22}{m:>15.2f}{m / medians[base_name]:>9.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    m = args.messages
    lossy = NetworkConfig(loss=0.1, duplication=0.1)
    _table(
        f"end to end, {m} messages, medians of {args.repeats}",
        {
            "bare put/get": lambda: bare(m),
            "bare get|timeout": lambda: bare_condition(m),
            "channel + get": lambda: channel(m, False),
            "channel + receive": lambda: channel(m, True),
            "channel lossy+dup": lambda: channel(m, True, lossy),
            "channel, plain inbox": lambda: channel(m, True, plain_inbox=True),
            "broadcast n=10 range": lambda: broadcast(m),
        },
        args.repeats,
    )
    _table(
        "delivery scheduling only (timeout + callback vs process per message)",
        {
            "timeout + callback": lambda: schedule_timeout(m),
            "process per message": lambda: schedule_process(m),
        },
        args.repeats,
    )


if __name__ == "__main__":
    main()
