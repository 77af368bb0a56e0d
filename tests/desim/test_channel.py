"""Tests of desim.network: latency, loss, duplication, partitions, range, fates, receive."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest
import simpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from desim.channel import Channel, Envelope, receive
from desim.latency import sample_latency
from desim.network import (
    FATES,
    GilbertElliott,
    LatencyConfig,
    LinkOverride,
    NetworkConfig,
    Partition,
    RadioOutage,
)


@dataclass(frozen=True)
class Ping:
    episode: int


def make(
    config: NetworkConfig, n: int = 2, seed: int = 0, **kw
) -> tuple[simpy.Environment, Channel]:
    env = simpy.Environment()
    return env, Channel(env, config, np.random.default_rng(seed), n, **kw)


def pump(env: simpy.Environment, ch: Channel, sends: list[tuple[float, int, int]]) -> None:
    """Send (t, src, dst) messages at their times (dst -1: broadcast), then run to the end."""

    def proc():
        for t, src, dst in sorted(sends):
            if t > env.now:
                yield env.timeout(t - env.now)
            if dst < 0:
                ch.broadcast(src, Ping(0))
            else:
                ch.send(src, dst, Ping(0))

    env.process(proc())
    env.run()


def delays(ch: Channel, src: int | None = None) -> np.ndarray:
    return np.array(
        [
            r["t_deliver"] - r["t_send"]
            for r in ch.records()
            if r["t_deliver"] is not None and (src is None or r["src"] == src)
        ]
    )


def fate_counts(ch: Channel) -> dict[str, int]:
    out = dict.fromkeys(FATES, 0)
    for r in ch.records():
        out[r["fate"]] += 1
    return out


def test_channel_boundary_validation():
    env = simpy.Environment()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="n must be"):
        Channel(env, NetworkConfig(), rng, 0)
    with pytest.raises(ValueError, match="vehicle 5"):
        Channel(env, NetworkConfig(outages=[RadioOutage(vehicle=5, start=0, end=1)]), rng, 3)
    with pytest.raises(ValueError, match="positions"):
        Channel(env, NetworkConfig(range=1.0), rng, 3)
    with pytest.raises(TypeError, match="rng"):
        Channel(env, NetworkConfig(), np.random.RandomState(0), 3)  # type: ignore[arg-type]
    ch = Channel(env, NetworkConfig(), rng, 3)
    with pytest.raises(ValueError, match="dst must be in"):
        ch.send(0, 3, "x")
    with pytest.raises(ValueError, match="src must be a vehicle"):
        ch.send(None, 1, "x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="differ"):
        ch.send(1, 1, "x")
    with pytest.raises(ValueError, match="timeout"):
        next(receive(env, ch.inboxes[0], -1.0))
    assert ch.records() == []  # rejected sends leave no record


# -- latency ---------------------------------------------------------------------------------

LATENCIES = [
    (LatencyConfig(kind="constant_jitter", base=0.01, jitter=0.002), stats.uniform(0.008, 0.004)),
    (LatencyConfig(kind="uniform", base=0.005, jitter=0.01), stats.uniform(0.005, 0.01)),
    (LatencyConfig(kind="exponential", base=0.002, mean=0.01), stats.expon(0.002, 0.01)),
    (
        LatencyConfig(kind="lognormal", base=0.001, mean=0.01, sigma=0.5),
        stats.lognorm(s=0.5, loc=0.001, scale=0.01),
    ),
]


@pytest.mark.parametrize(("latency", "expected"), LATENCIES, ids=[c.kind for c, _ in LATENCIES])
def test_latency_distribution_matches_config(latency, expected):
    env, ch = make(NetworkConfig(latency=latency), seed=1)
    pump(env, ch, [(0.05 * k, 0, 1) for k in range(3000)])
    d = delays(ch)
    assert len(d) == 3000
    assert stats.kstest(d, expected.cdf).pvalue > 1e-3
    # The same sample scaled by 0.9 is rejected: the check has power.
    assert stats.kstest(d * 0.9, expected.cdf).pvalue < 1e-3


@pytest.mark.parametrize(("latency", "expected"), LATENCIES, ids=[c.kind for c, _ in LATENCIES])
def test_sample_latency_matches_config(latency, expected):
    d = sample_latency(latency, np.random.default_rng(2), 3000)
    assert d.shape == (3000,) and (d >= 0).all()
    assert stats.kstest(d, expected.cdf).pvalue > 1e-3


def test_link_override_is_directed():
    slow = LatencyConfig(kind="uniform", base=0.5, jitter=0.1)
    cfg = NetworkConfig(links=[LinkOverride(src=0, dst=1, latency=slow)])
    env, ch = make(cfg)
    pump(env, ch, [(k * 1.0, 0, 1) for k in range(500)] + [(k * 1.0, 1, 0) for k in range(500)])
    assert stats.kstest(delays(ch, src=0), stats.uniform(0.5, 0.1).cdf).pvalue > 1e-3
    assert stats.kstest(delays(ch, src=1), stats.uniform(0.008, 0.004).cdf).pvalue > 1e-3


def test_jitter_reorders_messages():
    env, ch = make(NetworkConfig())  # default: 10 ms +- 2 ms
    pump(env, ch, [(k * 0.001, 0, 1) for k in range(200)])
    order = [e.message_id for e in ch.inboxes[1].items]
    assert sorted(order) == list(range(200))
    assert order != sorted(order)


# -- loss and duplication -------------------------------------------------------------------


def within(k: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


def test_bernoulli_loss_and_duplication_rates():
    p, q, n = 0.2, 0.15, 5000
    env, ch = make(NetworkConfig(loss=p, duplication=q), seed=3)
    pump(env, ch, [(k * 0.01, 0, 1) for k in range(n)])
    s = ch.statistics()
    assert s.sent == n
    assert within(s.copies, n, q)
    assert within(s.dropped_loss, s.records, p)  # each copy is lost independently
    assert s.delivered + s.duplicated + s.dropped_loss == s.records
    recs = ch.records()
    copies = [r for r in recs if r["copy"] == 1]
    originals = {r["message_id"]: r for r in recs if r["copy"] == 0}
    assert all(r["message_id"] in originals for r in copies)
    # A copy has its own, independent delay.
    both = [(originals[c["message_id"]], c) for c in copies if c["fate"] == "duplicated"]
    both = [(o, c) for o, c in both if o["fate"] == "delivered"]
    assert any(o["t_deliver"] != c["t_deliver"] for o, c in both)
    got = [e for e in ch.inboxes[1].items]
    assert sum(e.copy for e in got) == s.duplicated
    assert len(got) == s.delivered + s.duplicated


def loss_runs(ch: Channel) -> list[int]:
    runs, cur = [], 0
    for r in ch.records():
        if r["fate"] == "dropped_loss":
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    return runs


def test_gilbert_elliott_mean_burst_length():
    p_gb, p_bg, n = 0.05, 0.25, 20000
    burst = GilbertElliott(p_good_to_bad=p_gb, p_bad_to_good=p_bg)
    env, ch = make(NetworkConfig(burst=burst), seed=4)
    pump(env, ch, [(k * 0.001, 0, 1) for k in range(n)])
    runs = loss_runs(ch)
    m, sd = 1 / p_bg, math.sqrt(1 - p_bg) / p_bg  # Bad sojourns are geometric
    assert abs(np.mean(runs) - m) <= 4 * sd / math.sqrt(len(runs))
    rate = ch.statistics().dropped_loss / n
    assert abs(rate - p_gb / (p_gb + p_bg)) < 0.02
    # Bernoulli loss at the same rate has runs of mean 1 / (1 - p): far from bursty.
    env, ch = make(NetworkConfig(loss=rate), seed=4)
    pump(env, ch, [(k * 0.001, 0, 1) for k in range(n)])
    assert np.mean(loss_runs(ch)) < 1.5


# -- partitions and outages ------------------------------------------------------------------

PAIRS = [(i, j) for i in range(4) for j in range(4) if i != j]
TIMES = [0.5, 0.995, 1.5, 1.995, 2.0, 2.5]  # the window is [1, 2); delays are 8-12 ms


def by_pair_time(ch: Channel) -> dict[tuple[int, int, float], str]:
    return {(r["src"], r["dst"], r["t_send"]): r["fate"] for r in ch.records()}


def expected_cut(t: float, cut: bool) -> str:
    # Cut iff the flight [t, t + ~0.01] meets [1, 2): sent at 0.995 arrives after 1.
    return "dropped_partition" if cut and 0.99 < t < 2.0 else "delivered"


def test_partition_drops_exactly_cross_group_messages_in_window():
    part = Partition(start=1.0, end=2.0, groups=[[0, 1], [2, 3]])
    env, ch = make(NetworkConfig(partitions=[part]), n=4)
    pump(env, ch, [(t, i, j) for t in TIMES for i, j in PAIRS])
    fates = by_pair_time(ch)
    for (i, j, t), fate in fates.items():
        assert fate == expected_cut(t, (i < 2) != (j < 2)), (i, j, t)
    for r in ch.records():  # no cross-group message is delivered inside the window
        if r["t_deliver"] is not None and (r["src"] < 2) != (r["dst"] < 2):
            assert not 1.0 <= r["t_deliver"] < 2.0


def test_one_way_partition_and_implicit_group():
    # groups[0] = {0}; {1, 2} listed; 3 unlisted (its own implicit group).
    part = Partition(start=1.0, end=2.0, groups=[[0], [1, 2]], one_way=True)
    env, ch = make(NetworkConfig(partitions=[part]), n=4)
    pump(env, ch, [(t, i, j) for t in TIMES for i, j in PAIRS])
    for (i, j, t), fate in by_pair_time(ch).items():
        assert fate == expected_cut(t, i == 0), (i, j, t)
    two_way = Partition(start=1.0, end=2.0, groups=[[0, 1]])
    env, ch = make(NetworkConfig(partitions=[two_way]), n=4)
    pump(env, ch, [(t, i, j) for t in TIMES for i, j in PAIRS])
    for (i, j, t), fate in by_pair_time(ch).items():
        assert fate == expected_cut(t, (i < 2) != (j < 2)), (i, j, t)


def test_radio_outage_silences_one_vehicle():
    out = RadioOutage(vehicle=2, start=1.0, end=2.0)
    env, ch = make(NetworkConfig(outages=[out]), n=4)
    pump(env, ch, [(t, i, j) for t in TIMES for i, j in PAIRS])
    for (i, j, t), fate in by_pair_time(ch).items():
        if i == 2:  # the sender is silent at t_send only
            want = "dropped_partition" if 1.0 <= t < 2.0 else "delivered"
        elif j == 2:  # the receiver is deaf at t_deliver only
            want = "dropped_partition" if 0.99 < t < 1.99 else "delivered"
        else:
            want = "delivered"
        assert fate == want, (i, j, t)


def test_dead_sender_and_dead_receiver():
    dead: set[int] = set()
    env, ch = make(NetworkConfig(), n=3, alive=lambda v: v not in dead)

    def proc():
        ch.send(0, 1, "a")  # 1 dies in flight -> undeliverable
        dead.add(1)
        ch.send(1, 2, "b")  # dead sender -> dropped_partition
        ch.send(0, 2, "c")
        yield env.timeout(1.0)

    env.process(proc())
    env.run()
    assert [r["fate"] for r in ch.records()] == ["undeliverable", "dropped_partition", "delivered"]
    assert ch.inboxes[1].items == [] and [e.payload for e in ch.inboxes[2].items] == ["c"]


# -- range -----------------------------------------------------------------------------------


def test_broadcast_reaches_only_vehicles_in_range():
    pos = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.9], [3.0, 3.0]])
    calls = []

    def positions():
        calls.append(1)
        return pos

    env, ch = make(NetworkConfig(range=1.0), n=4, positions=positions)
    ids = ch.broadcast(0, Ping(7))
    assert len(ids) == 3 and ids == sorted(ids)
    env.run()
    assert [(r["dst"], r["fate"]) for r in ch.records()] == [
        (1, "delivered"),
        (2, "delivered"),
        (3, "dropped_range"),
    ]
    assert ch.inboxes[3].items == [] and ch.inboxes[1].items[0].episode == 7
    # The graph is the brute-force range graph; read once per instant.
    calls.clear()
    g = ch.links()
    want = {(i, j) for i in range(4) for j in range(i + 1, 4) if math.dist(pos[i], pos[j]) <= 1.0}
    assert {tuple(sorted(e)) for e in g.edges} == want and set(g.nodes) == set(range(4))
    assert ch.links() is g and len(calls) == 1
    pos = pos.copy()
    pos[3] = [0.2, 0.2]  # vehicle 3 comes into range
    env.run(until=env.now + 1.0)
    ch.broadcast(0, Ping(8))
    env.run()
    assert ch.records()[-1]["fate"] == "delivered" and ch.links() is not g
    with pytest.raises(ValueError, match="positions"):
        pos = np.zeros((3, 2))
        env.run(until=env.now + 1.0)
        ch.send(0, 1, "x")


def test_links_reflect_outages_and_partitions():
    cfg = NetworkConfig(
        outages=[RadioOutage(vehicle=3, start=0.0, end=1.0)],
        partitions=[Partition(start=0.0, end=1.0, groups=[[0], [1, 2, 3]], one_way=True)],
    )
    env, ch = make(cfg, n=4)
    assert {tuple(sorted(e)) for e in ch.links().edges} == {(1, 2)}
    env.run(until=1.0)
    assert ch.links().number_of_edges() == 6


# -- every record has exactly one fate --------------------------------------------------------


@st.composite
def scenarios(draw):
    n = draw(st.integers(2, 5))
    vid = st.integers(0, n - 1)
    window = st.tuples(st.floats(0, 2), st.floats(0.01, 1))
    kind = draw(st.sampled_from(["constant_jitter", "uniform", "exponential", "lognormal"]))
    cfg = NetworkConfig(
        latency=LatencyConfig(kind=kind, base=0.01, jitter=draw(st.floats(0, 0.01))),
        loss=draw(st.floats(0, 0.9)),
        duplication=draw(st.floats(0, 0.9)),
        burst=draw(
            st.none()
            | st.builds(
                GilbertElliott,
                p_good_to_bad=st.floats(0, 1),
                p_bad_to_good=st.floats(0.01, 1),
                loss_good=st.floats(0, 1),
                loss_bad=st.floats(0, 1),
            )
        ),
        partitions=[
            Partition(start=s, end=s + d, groups=[[v]], one_way=ow)
            for (s, d), v, ow in draw(st.lists(st.tuples(window, vid, st.booleans()), max_size=2))
        ],
        outages=[
            RadioOutage(vehicle=v, start=s, end=s + d)
            for (s, d), v in draw(st.lists(st.tuples(window, vid), max_size=2))
        ],
        range=draw(st.none() | st.floats(0.1, 1.5)),
    )
    sends = draw(st.lists(st.tuples(st.floats(0, 3), vid, st.integers(-1, n - 1)), max_size=40))
    sends = [(t, s, d) for t, s, d in sends if s != d]
    dead_at = draw(st.dictionaries(vid, st.floats(0, 3), max_size=n))
    seed = draw(st.integers(0, 2**32 - 1))
    return n, cfg, sends, dead_at, seed


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_every_record_has_exactly_one_fate(case):
    n, cfg, sends, dead_at, seed = case
    env = simpy.Environment()
    pos = np.random.default_rng(seed).random((n, 2))
    alive = (lambda v: env.now < dead_at.get(v, math.inf)) if dead_at else None
    ch = Channel(env, cfg, np.random.default_rng(seed), n, positions=lambda: pos, alive=alive)
    ids: list[int] = []

    def proc():
        for t, src, dst in sorted(sends):
            # env.now after a timeout is now + delay in floats, which can pass t by an
            # ulp: never ask SimPy for a negative delay.
            yield env.timeout(max(0.0, t - env.now))
            ids.extend(ch.broadcast(src, "b") if dst < 0 else [ch.send(src, dst, "u")])

    env.process(proc())
    for until in (1.5, None):  # mid-run (some in flight) and settled
        env.run(until=until)
        s = ch.statistics()
        recs = ch.records()
        assert sum(s.fates().values()) == s.records == len(recs) == s.sent + s.copies
        assert fate_counts(ch) == s.fates()
    assert s.in_flight == 0
    assert sorted(ids) == [r["message_id"] for r in recs if r["copy"] == 0] == list(range(s.sent))
    keys = [(r["message_id"], r["copy"]) for r in recs]
    assert len(set(keys)) == len(keys) and all(c in (0, 1) for _, c in keys)
    for r in recs:
        assert (r["t_deliver"] is not None) == (r["fate"] in ("delivered", "duplicated"))
        assert r["t_deliver"] is None or r["t_deliver"] >= r["t_send"]
    if cfg.range is None:
        assert s.dropped_range == 0
    if cfg.loss == 0 and cfg.burst is None:
        assert s.dropped_loss == 0
    if not (cfg.partitions or cfg.outages or dead_at):
        assert s.dropped_partition == 0
    if not dead_at:
        assert s.undeliverable == 0
    assert sum(len(b.items) for b in ch.inboxes) == s.delivered + s.duplicated


# -- receive and the get/timeout trap --------------------------------------------------------


def naive_receive(env, store, timeout):
    """The idiom receive() replaces: the losing get stays queued."""
    get = store.get()
    result = yield get | env.timeout(timeout)
    return result[get] if get in result else None


def trap(recv, store_factory):
    env = simpy.Environment()
    store, _ = store_factory(env)
    out = []

    def consumer():
        out.append((yield from recv(env, store, 1.0)))  # times out at t=1
        out.append((yield from recv(env, store, 5.0)))  # the item is put at t=2

    env.process(consumer())
    env.run()
    return out, store


def plain(env):
    store = simpy.Store(env)

    def producer():
        yield env.timeout(2.0)
        store.put("a")

    env.process(producer())
    return store, None


def channel_inbox(env):
    cfg = NetworkConfig(latency=LatencyConfig(kind="uniform", base=0.5, jitter=0.0))
    ch = Channel(env, cfg, np.random.default_rng(0), 2)

    def producer():
        yield env.timeout(1.5)
        ch.send(0, 1, "a")

    env.process(producer())
    return ch.inboxes[1], ch


@pytest.mark.parametrize("factory", [plain, channel_inbox])
def test_naive_get_or_timeout_loses_a_message(factory):
    out, store = trap(naive_receive, factory)
    assert out == [None, None] and store.items == []  # "a" went to the orphaned get


@pytest.mark.parametrize("factory", [plain, channel_inbox])
def test_receive_does_not_lose_it(factory):
    out, _ = trap(receive, factory)
    assert [None if m is None else getattr(m, "payload", m) for m in out] == [None, "a"]


@pytest.mark.parametrize("consumer_first", [True, False])
def test_item_arriving_exactly_at_the_deadline_is_kept(consumer_first):
    env = simpy.Environment()
    cfg = NetworkConfig(latency=LatencyConfig(kind="uniform", base=1.0, jitter=0.0))
    ch = Channel(env, cfg, np.random.default_rng(0), 2)
    got = []

    def consumer():
        got.append((yield from receive(env, ch.inboxes[1], 1.0)))  # deadline 1.0
        got.append((yield from receive(env, ch.inboxes[1], 0.0)))

    def producer():
        ch.send(0, 1, "a")  # delivered at exactly 1.0
        yield env.timeout(0)

    procs = [consumer, producer] if consumer_first else [producer, consumer]
    for p in procs:
        env.process(p())
    env.run()
    assert [m.payload for m in got if m is not None] == ["a"] and ch.inboxes[1].items == []


def test_timeout_fires_exactly_at_deadline_after_rearming():
    env, ch = make(NetworkConfig(), seed=5)
    returned = []

    def consumer():
        while True:
            t0 = env.now
            m = yield from receive(env, ch.inboxes[1], 0.5)
            returned.append((t0, env.now, m))
            if m is None:
                return

    def producer():
        for _ in range(30):
            ch.send(0, 1, "x")
            yield env.timeout(0.1)

    env.process(consumer())
    env.process(producer())
    env.run()
    t0, t1, m = returned[-1]
    assert m is None and t1 == t0 + 0.5 and t0 > 2.9
    assert sum(m is not None for _, _, m in returned) == 30


def test_two_readers_on_one_inbox_time_out_independently():
    env, ch = make(NetworkConfig())
    ends = {}

    def reader(name, timeout):
        m = yield from receive(env, ch.inboxes[1], timeout)
        ends[name] = (env.now, m)

    env.process(reader("a", 0.7))
    env.process(reader("b", 0.3))
    env.run()
    assert ends == {"a": (0.7, None), "b": (0.3, None)}


@pytest.mark.parametrize("same_instant", [False, True])
def test_interrupted_receive_keeps_the_message(same_instant):
    env, ch = make(NetworkConfig(latency=LatencyConfig(kind="uniform", base=1.0, jitter=0.0)))
    inbox = ch.inboxes[1]
    got = []

    def consumer():
        try:
            yield from receive(env, inbox, 5.0)
        except simpy.Interrupt:
            got.append("interrupted")
        got.append((yield from receive(env, inbox, 5.0)))

    def interrupter(proc):
        if same_instant:  # the item reaches the waiting get, then the interrupt lands
            ch.send(0, 1, "a")
            yield env.timeout(1.0)
        else:
            yield env.timeout(0.5)
            ch.send(0, 1, "a")  # arrives at 1.5, after the interrupt
        proc.interrupt()

    env.process(interrupter(env.process(consumer())))
    env.run()
    assert got[0] == "interrupted" and got[1] is not None and got[1].payload == "a"
    assert inbox.items == [] and inbox.get_queue == []


def test_receive_poll_and_forever():
    env = simpy.Environment()
    store = simpy.Store(env)
    store.put("a")
    got = []

    def consumer():
        got.append((yield from receive(env, store, 0.0)))
        got.append((yield from receive(env, store, 0.0)))
        got.append((yield from receive(env, store, None)))

    def producer():
        yield env.timeout(3.0)
        store.put("b")

    env.process(consumer())
    env.process(producer())
    env.run()
    assert got == ["a", None, "b"] and env.now == 3.0


# -- determinism and records -----------------------------------------------------------------

NOISY = NetworkConfig(
    latency=LatencyConfig(kind="exponential", base=0.001, mean=0.02),
    loss=0.2,
    duplication=0.2,
    burst=GilbertElliott(p_good_to_bad=0.1, p_bad_to_good=0.3),
)


def noisy_run(seed: int, cfg: NetworkConfig = NOISY) -> list[dict]:
    env, ch = make(cfg, n=4, seed=seed)
    pump(env, ch, [(k * 0.01, k % 4, -1) for k in range(200)])
    return ch.records()


def test_same_seed_same_records_bit_for_bit():
    a, b = noisy_run(11), noisy_run(11)
    assert a == b and len(a) > 600
    c = noisy_run(12)
    assert [r["fate"] for r in a] != [r["fate"] for r in c]
    assert [r["t_deliver"] for r in a] != [r["t_deliver"] for r in c]


def test_a_partition_does_not_shift_other_messages_draws():
    cut = NOISY.model_copy(update={"partitions": [Partition(start=0.5, end=1.0, groups=[[0]])]})
    base, other = noisy_run(13), noisy_run(13, cut)
    assert len(base) != len(other) or base != other
    touched = {r["message_id"] for r in other if r["fate"] == "dropped_partition"}
    assert touched

    def untouched(rs):
        return {(r["message_id"], r["copy"]): r for r in rs if r["message_id"] not in touched}

    assert untouched(base) == untouched(other)


def test_records_frame_and_statistics():
    env, ch = make(NetworkConfig(), n=3, run_id=7)
    ch.send(0, 1, Ping(4))
    ch.broadcast(2, "hello")
    frame = ch.records_frame()
    assert list(frame.columns) == [
        "run_id",
        "message_id",
        "copy",
        "episode",
        "kind",
        "src",
        "dst",
        "t_send",
        "t_deliver",
        "fate",
    ]
    assert frame["fate"].tolist() == ["in_flight"] * 3 and frame["t_deliver"].isna().all()
    env.run()
    frame = ch.records_frame()
    recs = ch.records()
    assert [r["episode"] for r in recs] == [4, None, None]
    for col in frame.columns:
        assert [None if pd.isna(v) else v for v in frame[col].tolist()] == [r[col] for r in recs]
    s = ch.statistics()
    assert s.by_kind == (("Ping", 1), ("str", 2)) and s.delivered == 3 and s.sent == 3
    items = ch.inboxes[1].items
    assert all(isinstance(e, Envelope) for e in items)
    assert sorted(e.kind for e in items) == ["Ping", "str"]
    assert all(isinstance(r["t_send"], float) for r in recs)
    with pytest.raises(AttributeError):
        items[0].src = 2  # type: ignore[misc]
    empty = make(NetworkConfig())[1].records_frame()
    assert len(empty) == 0 and len(empty.columns) == 10
