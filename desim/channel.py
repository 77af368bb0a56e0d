"""Asynchronous, lossy message channel between vehicles (seed Section IV; docs/reading.md 4-5).

Its configuration is :class:`desim.network.NetworkConfig`.  The module is longer than
most because :class:`Channel` is one object: every message's fate is decided from one
row of draws at send time and settled at delivery, and the send and delivery halves
share those records and counters.

The seed assumes "agents can send each other structured messages" and adds timeouts to
the help protocol "should a message be lost".  This module supplies the adversary those
timeouts exist for: per-message latency (so reordering), Bernoulli and Gilbert-Elliott
burst loss, duplication, partitions, radio outages and a communication range.

Fate of a message
-----------------
Every record (an original message or its duplicate copy) gets exactly one fate.  All
checks but the last are decided at send time, because the delay is drawn at send time and
so the delivery instant is already known:

1. sender dead (``alive(src)`` false) or in a radio outage at ``t_send``
   -> ``dropped_partition`` (the radio is silent; no duplicate is made);
2. ``dst`` farther than ``range`` from ``src`` at ``t_send`` -> ``dropped_range``
   (no duplicate is made);
3. the flight ``[t_send, t_deliver]`` overlaps a partition window ``[start, end)`` that
   cuts ``src -> dst``, or ``dst`` is in a radio outage at ``t_deliver``
   -> ``dropped_partition``.  So no cross-group message is sent *or* delivered inside a
   window, and messages sent after ``end`` flow again;
4. Bernoulli loss (``loss``) or the link's Gilbert-Elliott chain -> ``dropped_loss``
   (each directed link has its own chain, advanced by every copy reaching this step);
5. at delivery, ``alive(dst)`` false -> ``undeliverable``; else ``delivered`` (original)
   or ``duplicated`` (the copy), with ``t_deliver`` set.

A message passing steps 1-2 gets, with probability ``duplication``, a second copy with
the same ``message_id`` and ``copy=1``; the copy draws its own delay and goes through
steps 3-5 on its own.  A record still in flight when read has fate ``in_flight`` (at the
end of a run these are the messages the clock stopped on).  Hence, at any time,
``sum(fate counts) == records == sent + copies`` (see :class:`ChannelStatistics`).

Determinism
-----------
Message ``m`` (each broadcast receiver gets its own id) consumes row ``m`` of a block of
draws from the ``network`` generator: eleven numbers, whatever its fate, so the same
seed gives the same fates and times bit for bit, and a change of partitions or range does
not shift the latencies of unaffected messages.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Generator
from dataclasses import dataclass, fields
from typing import Any, cast

import networkx as nx
import numpy as np
import pandas as pd
import simpy
from simpy.resources.store import StoreGet

from desim.latency import latency_sampler
from desim.network import FATES, NetworkConfig, max_vehicle
from desim.tables import MESSAGE_COLUMNS

__all__ = ["Channel", "ChannelStatistics", "Envelope", "receive"]


@dataclass(frozen=True, slots=True)
class Envelope:
    """One delivered copy of a message, as found in a receiver's inbox.

    ``message_id`` is shared by an original and its duplicate (``copy`` 0 / 1), so a
    receiver can de-duplicate on it.  ``episode`` is ``payload.episode`` when present.
    """

    message_id: int
    src: int
    dst: int
    kind: str
    payload: object
    t_send: float
    copy: int
    episode: int | None


@dataclass(frozen=True, slots=True)
class ChannelStatistics:
    """Immutable snapshot of a channel's counters.

    ``sent`` counts original messages (ids), ``copies`` the duplicates made; the fate
    counts (``delivered`` ... ``in_flight``) sum to ``records == sent + copies``.
    ``by_kind`` gives original messages per payload kind, sorted by kind.
    """

    sent: int
    copies: int
    delivered: int
    duplicated: int
    dropped_loss: int
    dropped_partition: int
    dropped_range: int
    undeliverable: int
    in_flight: int
    by_kind: tuple[tuple[str, int], ...]

    @property
    def records(self) -> int:
        """Number of records (originals plus duplicate copies)."""
        return self.sent + self.copies

    def fates(self) -> dict[str, int]:
        """Count per fate, keys in :data:`FATES` order."""
        return {f: getattr(self, f) for f in FATES}


def _envelope_factory() -> Callable[..., Envelope]:
    """A constructor of :class:`Envelope` about twice as fast as the generated ``__init__``.

    The frozen dataclass ``__init__`` goes through ``object.__setattr__`` once per field
    (~0.9 us, a tenth of a message's cost); calling the slot descriptors directly does
    the same stores in ~0.45 us.  Field order is the dataclass order.
    """
    setters = [Envelope.__dict__[f.name].__set__ for f in fields(Envelope)]
    s0, s1, s2, s3, s4, s5, s6, s7 = setters
    new = object.__new__

    def make(
        mid: int, src: int, dst: int, kind: str, payload: object, t: float, copy: int, ep: Any
    ) -> Envelope:
        e = new(Envelope)
        s0(e, mid)
        s1(e, src)
        s2(e, dst)
        s3(e, kind)
        s4(e, payload)
        s5(e, t)
        s6(e, copy)
        s7(e, ep)
        return e

    return make


_make_envelope = _envelope_factory()

# Column indices of a record (send-time tuple + t_deliver + fate).
_ID, _COPY, _EPISODE, _KIND, _SRC, _DST, _TSEND, _TDELIVER, _FATE = range(9)
_COLUMNS = tuple(c for c in MESSAGE_COLUMNS if c != "run_id")  # the record's field order
_BLOCK = 512  # rows of draws fetched from the generator at once
_WIDTH = 11  # per message: 9 uniforms + 2 normals (see _transmit)


class Channel:
    """The message channel of one run: ``n`` inboxes and the fate of every message.

    Parameters
    ----------
    env
        The SimPy environment whose clock stamps and schedules messages.
    config
        What the network does to messages.
    rng
        The run's ``network`` stream; the only source of randomness here.
    n
        Number of vehicles (ids ``0 .. n-1``).
    positions
        ``() -> array (n, 2)`` of current positions; required when ``config.range`` is set.
        Read at most once per simulated instant (cached by ``env.now``).
    alive
        ``vehicle -> bool``; a dead vehicle neither sends nor receives (``None``: all alive).
    run_id
        Copied into every record.

    Attributes
    ----------
    inboxes : list[simpy.Store]
        One unbounded store of :class:`Envelope` per vehicle; read it with :func:`receive`.
    """

    def __init__(
        self,
        env: simpy.Environment,
        config: NetworkConfig,
        rng: np.random.Generator,
        n: int,
        *,
        positions: Callable[[], np.ndarray] | None = None,
        alive: Callable[[int], bool] | None = None,
        run_id: int = 0,
    ) -> None:
        if not isinstance(config, NetworkConfig):
            raise TypeError(f"config must be a NetworkConfig, got {type(config).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if max_vehicle(config) >= n:
            raise ValueError(f"config mentions vehicle {max_vehicle(config)} but n={n}")
        if config.range is not None and positions is None:
            raise ValueError(f"positions is required when range is set (range={config.range})")
        self.env = env
        self.config = config
        self.n = int(n)
        self.run_id = run_id
        self.inboxes: list[simpy.Store] = [_Inbox(env) for _ in range(self.n)]
        self._rng = rng
        self._positions = positions
        self._alive = alive
        # Records are column lists of atomic values (immutable tuples for the send-time part)
        # so that a long run does not fill the garbage collector with mutable containers.
        self._meta: list[tuple[Any, ...]] = []  # message_id, copy, episode, kind, src, dst, t_send
        self._tdeliver: list[float | None] = []
        self._fate: list[str] = []
        self._next_id = 0
        self._u: list[float] = []  # flat block of draws, _WIDTH per message
        self._pos = 0
        self._default_latency = latency_sampler(config.latency)
        self._link_latency = {(o.src, o.dst): latency_sampler(o.latency) for o in config.links}
        self._loss = float(config.loss)
        self._dup = float(config.duplication)
        self._burst = config.burst
        self._bad: dict[tuple[int, int], bool] = {}  # Gilbert-Elliott state per directed link
        self._range2 = None if config.range is None else float(config.range) ** 2
        self._outages = [(o.vehicle, o.start, o.end) for o in config.outages]
        self._partitions = [
            (p.start, p.end, {v: k for k, g in enumerate(p.groups) for v in g}, p.one_way)
            for p in config.partitions
        ]
        self._adj_t: float | None = None  # sim time of the cached range adjacency
        self._adj: list[list[bool]] = []
        self._graph_t: float | None = None
        self._graph: nx.Graph | None = None
        self._deliver_cb = self._deliver  # bound once: one attribute lookup per message
        self._observer: Any = None

    def observe(self, observer: Any) -> None:
        """Tell ``observer`` of every copy put in flight and every one never delivered.

        ``observer.in_flight(dst, payload)`` is called when a copy is scheduled for
        delivery and ``observer.gone(dst, payload)`` when a scheduled copy finds its
        receiver dead (the protocol's invariant monitor keeps the messages in flight so).
        """
        self._observer = observer

    # -- public API ---------------------------------------------------------------------

    def send(self, src: int, dst: int, payload: object) -> int:
        """Unicast ``payload`` from ``src`` to ``dst``; returns the message id."""
        src = self._vehicle("src", src)
        dst = self._vehicle("dst", dst)
        if src == dst:
            raise ValueError(f"dst must differ from src, got src=dst={src}")
        mid = self._next_id
        self._next_id += 1
        self._transmit(mid, src, dst, payload, type(payload).__name__)
        return mid

    def broadcast(self, src: int, payload: object) -> list[int]:
        """Send ``payload`` to every other vehicle, one message (and record) each, in id order.

        With a range set, receivers out of range get a ``dropped_range`` record.
        """
        src = self._vehicle("src", src)
        kind = type(payload).__name__
        ids = []
        for dst in range(self.n):
            if dst != src:
                mid = self._next_id
                self._next_id += 1
                self._transmit(mid, src, dst, payload, kind)
                ids.append(mid)
        return ids

    def links(self) -> nx.Graph:
        """The current (frozen) communication graph on nodes ``0 .. n-1``.

        Edge ``{i, j}`` iff a message sent now would pass the send-time checks in both
        directions: both alive, neither in an outage, within range, and not cut by an
        active partition (a one-way cut removes the edge).  Cached per simulated instant.
        """
        now = self.env.now
        if self._graph is None or self._graph_t != now:
            g = nx.Graph()
            g.add_nodes_from(range(self.n))
            ok = [self._can_send(v, now) for v in range(self.n)]
            g.add_edges_from(
                (i, j)
                for i in range(self.n)
                for j in range(i + 1, self.n)
                if ok[i]
                and ok[j]
                and self._in_range(i, j, now)
                and not self._cut(i, j, now, now)
                and not self._cut(j, i, now, now)
            )
            self._graph, self._graph_t = nx.freeze(g), now
        return self._graph

    def records(self) -> list[dict[str, Any]]:
        """The ``messages`` table rows (docs/reading.md 5), in (message_id, copy) order."""
        rid = self.run_id
        return [
            {"run_id": rid, **dict(zip(_COLUMNS, (*m, t, f), strict=True))}
            for m, t, f in zip(self._meta, self._tdeliver, self._fate, strict=True)
        ]

    def records_frame(self) -> pd.DataFrame:
        """:meth:`records` as a DataFrame with nullable ``episode`` and ``t_deliver``."""
        cols: list[Any] = list(zip(*self._meta, strict=True)) if self._meta else [()] * 7
        cols += [self._tdeliver, self._fate]
        cols = [[self.run_id] * len(self._meta), *cols]
        return pd.DataFrame(
            {
                name: pd.Series(values, dtype=dtype)
                for (name, dtype), values in zip(MESSAGE_COLUMNS.items(), cols, strict=True)
            }
        )

    def statistics(self) -> ChannelStatistics:
        """Snapshot of the counters, computed from the records (one source of truth)."""
        counts = dict.fromkeys(FATES, 0)
        for f in self._fate:
            counts[f] += 1
        kinds: dict[str, int] = {}
        copies = 0
        for m in self._meta:
            if m[_COPY]:
                copies += 1
            else:
                kinds[m[_KIND]] = kinds.get(m[_KIND], 0) + 1
        return ChannelStatistics(
            sent=len(self._meta) - copies,
            copies=copies,
            by_kind=tuple(sorted(kinds.items())),
            **counts,
        )

    # -- internals ------------------------------------------------------------------------

    def _vehicle(self, name: str, v: int) -> int:
        try:
            v = operator.index(v)
        except TypeError:
            raise ValueError(f"{name} must be a vehicle id (int), got {v!r}") from None
        if not 0 <= v < self.n:
            raise ValueError(f"{name} must be in [0, {self.n}), got {v}")
        return v

    def _can_send(self, v: int, t: float) -> bool:
        return (self._alive is None or self._alive(v)) and not self._in_outage(v, t)

    def _in_range(self, src: int, dst: int, t: float) -> bool:
        if self._range2 is None:
            return True
        if self._adj_t != t:
            p = np.asarray(self._positions(), dtype=float)  # type: ignore[misc]
            if p.shape != (self.n, 2) or not np.isfinite(p).all():
                raise ValueError(f"positions() must return finite (n={self.n}, 2), got {p.shape}")
            d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=-1)
            self._adj, self._adj_t = (d2 <= self._range2).tolist(), t
        return self._adj[src][dst]

    def _cut(self, src: int, dst: int, t0: float, t1: float) -> bool:
        """Whether a partition cuts ``src -> dst`` at some instant of ``[t0, t1]``."""
        for start, end, group, one_way in self._partitions:
            if t0 < end and t1 >= start:
                gs, gd = group.get(src, -1), group.get(dst, -1)
                if (gs == 0 and gd != 0) if one_way else gs != gd:
                    return True
        return False

    def _in_outage(self, v: int, t: float) -> bool:
        return any(o[0] == v and o[1] <= t < o[2] for o in self._outages)

    def _burst_lost(self, src: int, dst: int, u_step: float, u_burst: float) -> bool:
        """Advance the Gilbert-Elliott chain of ``src -> dst`` one message; lost?"""
        ge = self._burst
        key = (src, dst)
        bad = self._bad.get(key, False)
        bad = u_step >= ge.p_bad_to_good if bad else u_step < ge.p_good_to_bad  # type: ignore[union-attr]
        self._bad[key] = bad
        return u_burst < (ge.loss_bad if bad else ge.loss_good)  # type: ignore[union-attr]

    def _transmit(self, mid: int, src: int, dst: int, payload: object, kind: str) -> None:
        # Draw layout of message mid at u[i:i+11]: original [lat, loss, step, burst, dup],
        # copy [lat, loss, step, burst], normals [z, z_copy] for lognormal delays.
        i = self._pos
        if i == len(self._u):
            # Fixed block shape and order (uniforms, then normals) keep the stream reproducible.
            block = np.hstack(
                (self._rng.random((_BLOCK, 9)), self._rng.standard_normal((_BLOCK, 2)))
            )
            self._u, i = block.ravel().tolist(), 0
        self._pos = i + _WIDTH
        u = self._u
        now = float(self.env.now)  # the clock starts at int 0; keep the t_send column float
        episode = getattr(payload, "episode", None)
        if (self._alive is not None and not self._alive(src)) or (
            self._outages and self._in_outage(src, now)
        ):
            fate = "dropped_partition"
        elif self._range2 is not None and not self._in_range(src, dst, now):
            fate = "dropped_range"
        else:
            sample = self._link_latency.get((src, dst), self._default_latency)
            delay = sample(u[i], u[i + 9])
            self._leg(mid, 0, src, dst, payload, kind, episode, now, delay, u[i + 1 : i + 4])
            if u[i + 4] < self._dup:
                delay = sample(u[i + 5], u[i + 10])
                self._leg(mid, 1, src, dst, payload, kind, episode, now, delay, u[i + 6 : i + 9])
            return
        self._meta.append((mid, 0, episode, kind, src, dst, now))
        self._tdeliver.append(None)
        self._fate.append(fate)

    def _leg(
        self,
        mid: int,
        copy: int,
        src: int,
        dst: int,
        payload: object,
        kind: str,
        episode: Any,
        now: float,
        delay: float,
        draws: list[float],
    ) -> None:
        """Steps 3-4 of the module docstring for one copy; schedule it if it survives."""
        t = now + delay
        self._meta.append((mid, copy, episode, kind, src, dst, now))
        self._tdeliver.append(None)
        if (self._partitions and self._cut(src, dst, now, t)) or (
            self._outages and self._in_outage(dst, t)
        ):
            self._fate.append("dropped_partition")
            return
        # The chain advances for every transmitted copy, whatever the Bernoulli draw says.
        burst = self._burst is not None and self._burst_lost(src, dst, draws[1], draws[2])
        if burst or draws[0] < self._loss:
            self._fate.append("dropped_loss")
            return
        index = len(self._fate)
        self._fate.append("in_flight")
        if self._observer is not None:
            self._observer.in_flight(dst, payload)
        envelope = _make_envelope(mid, src, dst, kind, payload, now, copy, episode)
        self.env.timeout(delay, (index, envelope)).callbacks.append(self._deliver_cb)

    def _deliver(self, event: simpy.Event) -> None:
        index, envelope = cast(tuple[int, Envelope], event.value)
        dst = envelope.dst
        if self._alive is not None and not self._alive(dst):
            self._fate[index] = "undeliverable"
            if self._observer is not None:
                self._observer.gone(dst, envelope.payload)
            return
        self._tdeliver[index] = self.env.now
        self._fate[index] = "duplicated" if envelope.copy else "delivered"
        # Hand over directly instead of store.put(): same effect on an unbounded Store
        # (a waiting get gets the item, else it is queued) without one Put event per
        # message: measured 10.1 -> 8.9 us per message (benchmarks/network.py setup).
        store = self.inboxes[dst]
        if store.get_queue:
            store.get_queue.pop(0).succeed(envelope)
        else:
            store.items.append(envelope)


class _Inbox(simpy.Store):
    """Unbounded store of one vehicle's envelopes, with one reusable receive timer.

    A plain timed receive costs one Timeout event per call, and most of them fire long
    after the message arrived.  Successive receives on an inbox have increasing deadlines,
    so :func:`receive` keeps a single timer per inbox: when it fires before the current
    waiter's deadline it re-arms for the remainder (so it fires about once per timeout
    period instead of once per message): measured 9.5 -> 7 us per message end to end.
    """

    def __init__(self, env: simpy.Environment) -> None:
        super().__init__(env)
        self.waiter: StoreGet | None = None  # the get of the receive using the timer
        self.deadline = 0.0
        self.timer: simpy.Event | None = None  # the live timer (older ones are ignored)
        self.timer_at = 0.0


def _inbox_timer(event: simpy.Event) -> None:
    inbox = cast(_Inbox, event.value)
    if inbox.timer is not event:
        return  # superseded by an earlier-firing timer
    inbox.timer = None
    get = inbox.waiter
    if get is None or get.triggered:
        return
    env = inbox._env
    if inbox.deadline <= env.now:
        get.cancel()  # out of the store's queue, so it can no longer swallow an item
        get.succeed(None)
    else:
        # deadline - now is exact once now >= deadline / 2 (Sterbenz), so the chain of
        # re-arms ends exactly at the deadline.
        _arm(inbox, env, inbox.deadline - env.now, inbox.deadline)


def _arm(inbox: _Inbox, env: simpy.Environment, delay: float, at: float) -> None:
    timer = env.timeout(delay, inbox)
    timer.callbacks.append(_inbox_timer)
    inbox.timer, inbox.timer_at = timer, at


def _expire(event: simpy.Event) -> None:
    """Timeout callback of :func:`receive` on a plain store: withdraw the get, wake with None."""
    get = cast(StoreGet, event.value)
    if not get.triggered:
        get.cancel()
        get.succeed(None)


def receive(
    env: simpy.Environment, store: simpy.Store, timeout: float | None
) -> Generator[simpy.Event, Any, Any]:
    """Wait up to ``timeout`` for the next item of ``store``; return it, or None on timeout.

    Use as ``msg = yield from receive(env, inbox, 0.5)``; ``timeout=None`` waits forever.
    Works on any unbounded :class:`simpy.Store`; items must not be None (None means
    "timed out").

    The naive ``yield store.get() | env.timeout(t)`` leaves the get pending when the
    timeout wins; the next put then fills that orphaned get and the item is lost.  Here
    the timeout withdraws the get (``cancel``) unless it was already satisfied in the same
    instant, in which case the item is returned.  If the waiting process is interrupted,
    the get is withdrawn too, and an item it had already taken is put back at the head of
    the store.
    """
    if timeout is not None and not timeout >= 0:
        raise ValueError(f"timeout must be >= 0 or None, got {timeout!r}")
    get = store.get()
    expiry = None
    inbox = None
    if timeout is not None and not get.triggered:
        if type(store) is _Inbox and store.waiter is None:
            inbox = store
            deadline = env.now + timeout
            inbox.waiter, inbox.deadline = get, deadline
            if inbox.timer is None or inbox.timer_at > deadline:
                _arm(inbox, env, timeout, deadline)
        else:  # plain store, or a second concurrent reader: a timer of its own
            expiry = env.timeout(timeout, get)
            expiry.callbacks.append(_expire)
    try:
        return (yield get)
    except BaseException:
        if expiry is not None and expiry.callbacks is not None:
            expiry.callbacks.remove(_expire)
        if not get.triggered:
            get.cancel()
        elif get.value is not None:
            store.items.insert(0, get.value)
        raise
    finally:
        if inbox is not None:
            inbox.waiter = None
