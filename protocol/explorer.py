"""The checker's model of the system: one successor function over global states.

A global state is the local state of every vehicle's machine (interned ids of
:class:`protocol._space.LocalSpace`), the multiset of messages in flight and the budgets
left (faults, recoveries, duplicates).  :class:`Explorer` enumerates every successor of a
state (deliveries, losses, duplications, timer firings, faults, recoveries, cost
outcomes; see :mod:`protocol.checker`), evaluates the checked properties of
:mod:`protocol.properties` on each step, and maps states to their canonical form under
the symmetry of interchangeable vehicles.  :mod:`protocol.checker` searches it, in
Python or compiled (:mod:`protocol._kernel`).
"""

from __future__ import annotations

import itertools
from array import array
from collections.abc import Iterator

from protocol._space import LocalSpace, Model
from protocol.config import ProtocolConfig
from protocol.counterexample import TraceStep, describe, show
from protocol.fsm import Variant
from protocol.machine import initial_state
from protocol.properties import (
    Finding,
    orphan_candidates,
    orphan_findings,
    pair_findings,
    timer_findings,
)

__all__ = ["Explorer", "Flags", "Ids", "Label", "Succ"]

# A successor: (label, machines, net, env, flags as ((vehicle, properties), ...)).
# label = (what, vehicle or item, outcome); env = faults left per vehicle, recoveries
# left per vehicle, duplicates left.
Ids = tuple[int, ...]  # machines (local state ids), the net (item ids), budgets
Label = tuple[str, int, "int | str"]
Flags = tuple[tuple[int, tuple[str, ...]], ...]
Succ = tuple[Label, Ids, Ids, Ids, Flags]


class Explorer:
    """The global model: one successor function, one global-state type, the reductions."""

    def __init__(
        self, var: Variant, cfg: ProtocolConfig, model: Model, loss: bool, dups: int,
        prune: bool, symmetry: bool,
    ) -> None:  # fmt: skip
        self.var, self.cfg, self.model = var, cfg, model
        self.sp = LocalSpace(var, cfg, model)
        self.n, self.loss, self.prune = model.n, loss, prune
        self.exit_on = cfg.exit_on_waypoint
        self.env0 = (
            *(model.fault_budget(v) for v in range(self.n)),
            *(model.recovery_budget(v) for v in range(self.n)),
            dups,
        )
        self.budget = tuple(model.episode_budget(v) for v in range(self.n))
        self.perms = self._perms() if symmetry else [tuple(range(self.n))]
        self._facts: dict[Ids, tuple[list[Finding], list[tuple[int, int, int]]]] = {}
        self._heads: dict[Ids, tuple[Ids, tuple[Ids, ...]]] = {}
        # the local steps the exploration itself took (the dead-message closure takes
        # others): their transitions are the coverage report
        self.taken: set[tuple[int, int]] | None = set()

    def _perms(self) -> list[tuple[int, ...]]:
        """Permutations of interchangeable vehicles (identity first).

        Vehicles are interchangeable when they play the same part: helpers among
        themselves, requesters with equal budgets among themselves (in the ``shared``
        point mode the pair {0, 1} only with each other).
        """
        m = self.model
        groups: dict[tuple[object, ...], list[int]] = {}
        for v in range(m.n):
            part = (
                "helper"
                if v >= m.requesters
                else ("pair" if m.points == "shared" and v < 2 else "requester")
            )
            groups.setdefault((part, m.budgets(v)), []).append(v)
        blocks = list(groups.values())
        out = []
        for parts in itertools.product(*(itertools.permutations(b) for b in blocks)):
            perm = list(range(m.n))
            for block, image in zip(blocks, parts, strict=True):
                for a, b in zip(block, image, strict=True):
                    perm[a] = b
            out.append(tuple(perm))
        out.sort(key=lambda p: p != tuple(range(m.n)))
        return out

    def close(self) -> None:
        """Intern every item of the universe and every local state any vehicle can reach
        under any event (and their renamings), in a fixed order.

        Both searches start from this, so they number local states and items alike, store
        the same canonical states in the same order and report the same traces.
        """
        sp = self.sp
        for dst, m in sorted(sp._universe_set, key=repr):
            sp.iid(dst, m)
        done = 0
        self.initial()
        while True:
            n_local = len(sp.states)
            for k in range(done, n_local):
                sp.successors(k)
                for perm in self.perms[1:]:
                    sp.rename_state(perm, k)
            for perm in self.perms[1:]:
                for it in range(len(sp.items)):
                    sp.rename_item(perm, it)
            if len(sp.states) == n_local:
                break
            done = n_local

    # ---- global states

    def initial(self) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        machines = tuple(self.sp.sid(initial_state(v, self.cfg)) for v in range(self.n))
        return machines, (), self.env0

    def encode(self, machines: Ids, net: Ids, env: Ids) -> bytes:
        """The stored form: the least image under the symmetries, packed as bytes.

        Images are compared machines first, then budgets, then messages, so the
        messages of an image are renamed only when its machines tie with the best.
        """
        if len(self.perms) == 1:
            return array("I", (*machines, *env, *net)).tobytes()
        head_key = (*machines, *env)
        hit = self._heads.get(head_key)
        if hit is None:
            hit = self._heads[head_key] = self._least_head(machines, env)
        best, best_perms = hit
        sp = self.sp
        if len(best_perms) == 1:
            perm = best_perms[0]
            if perm is self.perms[0]:
                return array("I", (*best, *net)).tobytes()
            return array("I", (*best, *sorted(sp.rename_item(perm, i) for i in net))).tobytes()
        tail = min(
            tuple(sorted(net if perm is self.perms[0] else (sp.rename_item(perm, i) for i in net)))
            for perm in best_perms
        )
        return array("I", (*best, *tail)).tobytes()

    def _least_head(self, machines: Ids, env: Ids) -> tuple[Ids, tuple[Ids, ...]]:
        """The least renamed (machines, budgets) and the permutations that give it."""
        n, sp = self.n, self.sp
        best = (*machines, *env)
        best_perms = [self.perms[0]]
        for perm in self.perms[1:]:
            ms = [0] * n
            fl = [0] * n
            rc = [0] * n
            for v in range(n):
                w = perm[v]
                ms[w] = sp.rename_state(perm, machines[v])
                fl[w], rc[w] = env[v], env[n + v]
            head = (*ms, *fl, *rc, env[-1])
            if head < best:
                best, best_perms = head, [perm]
            elif head == best:
                best_perms.append(perm)
        return best, tuple(best_perms)

    def decode(self, key: bytes) -> tuple[Ids, Ids, Ids]:
        flat = array("I", key).tolist()
        n = self.n
        return tuple(flat[:n]), tuple(flat[3 * n + 1 :]), tuple(flat[n : 3 * n + 1])

    # ---- one step of one machine

    def _apply(self, machines: Ids, v: int, e: int, net: Ids) -> tuple[Ids, Ids, tuple[str, ...]]:
        """Step machine ``v`` on event ``e``: new machines, new net, step flags."""
        sp = self.sp
        k = machines[v]
        r = sp.memo.get((k, e))
        if r is None:
            r = sp.run(k, e)
        if self.taken is not None:
            self.taken.add((k, e))
        k2, sends, flags = r
        if k2 != k:
            machines = (*machines[:v], k2, *machines[v + 1 :])
            if self.prune and net:
                # dead is monotone along a machine's run: only its own inbox can die now
                dm, dst = sp.dead_memo, sp.item_dst
                keep = []
                for it in net:
                    if dst[it] == v:
                        d = dm.get((k2, it))
                        if d is None:
                            d = sp.dead(k2, it)
                        if d:
                            continue
                    keep.append(it)
                if len(keep) != len(net):
                    net = tuple(keep)
        if sends:
            if self.prune:
                dm, dst = sp.dead_memo, sp.item_dst
                alive: list[int] = []
                for it in sends:
                    kd = machines[dst[it]]
                    d = dm.get((kd, it))
                    if d is None:
                        d = sp.dead(kd, it)
                    if not d:
                        alive.append(it)
                sends = tuple(alive)
            if sends:
                net = tuple(sorted((*net, *sends)))
        return machines, net, flags

    def successors(self, machines: Ids, net: Ids, env: Ids) -> Iterator[Succ]:
        """Every event enabled in a global state, with the state it leads to."""
        sp, n = self.sp, self.n
        last = -1
        for pos, it in enumerate(net):
            if it == last:
                continue  # identical copies give identical successors
            last = it
            rest = net[:pos] + net[pos + 1 :]
            if self.loss:
                yield ("lose", it, 0), machines, rest, env, ()
            if env[-1]:
                yield (
                    ("dup", it, 0),
                    machines,
                    tuple(sorted((*net, it))),
                    (*env[:-1], env[-1] - 1),
                    (),
                )
            dst = sp.item_dst[it]
            for outcome, e in sp.deliveries[it]:
                ms2, net2, fl = self._apply(machines, dst, e, rest)
                yield ("deliver", it, outcome), ms2, net2, env, ((dst, fl),) if fl else ()
        cap = self.model.fleet_episodes
        room = cap is None or sum(sp.states[k].episode_counter for k in machines) < cap
        for v, k in enumerate(machines):
            for name, e in sp.timers[k]:
                if name == "rerequest" and not room:
                    continue  # the fleet's episode budget is spent
                ms2, net2, fl = self._apply(machines, v, e, net)
                yield ("timer", v, name), ms2, net2, env, ((v, fl),) if fl else ()
            if sp.faulty[k]:
                if env[n + v]:
                    ms2, net2, fl = self._apply(machines, v, sp.recover_eid, net)
                    env2 = (*env[: n + v], env[n + v] - 1, *env[n + v + 1 :])
                    yield ("recover", v, 0), ms2, net2, env2, ((v, fl),) if fl else ()
            elif env[v] and room and sp.fault_ok(k):
                ms2, net2, fl = self._apply(machines, v, sp.fault[k], net)
                env2 = (*env[:v], env[v] - 1, *env[v + 1 :])
                yield ("fault", v, 0), ms2, net2, env2, ((v, fl),) if fl else ()
            if self.exit_on and sp.heading[k] is not None:
                ms2, net2, fl = self._apply(machines, v, sp.reached_eid, net)
                yield ("reached", v, 0), ms2, net2, env, ((v, fl),) if fl else ()

    # ---- state properties (protocol.properties, evaluated on the interned states)

    def state_findings(self, machines: Ids, net: Ids) -> list[Finding]:
        facts = self._facts.get(machines)
        if facts is None:
            states = [self.sp.states[k] for k in machines]
            heads = [(v, h) for v, k in enumerate(machines) if (h := self.sp.heading[k])]
            found = timer_findings(self.var, states) + pair_findings(heads)
            facts = self._facts[machines] = (found, orphan_candidates(states, heads))
        found, cands = facts
        if cands:
            states = [self.sp.states[k] for k in machines]
            flying = [self.sp.items[i] for i in net]
            found = found + orphan_findings(self.var, self.cfg, states, cands, flying)
        return found

    def waiting(self, machines: Ids) -> list[int]:
        return [
            v for v, k in enumerate(machines) if self.sp.states[k].role_state in self.var.waiting
        ]

    # ---- printable and replayable forms

    def step_of(self, label: Label, machines: Ids) -> TraceStep:
        what, x, outcome = label
        if what in ("lose", "dup", "deliver"):
            dst, m = self.sp.items[x]
            return TraceStep(what, dst, m, int(outcome))
        if what == "timer":
            return TraceStep("timer", x, None, 0, str(outcome))
        return TraceStep(what, x, None, 0)

    def show_state(self, machines: Ids, net: Ids) -> tuple[str, ...]:
        sp = self.sp
        shown = ", ".join(f"{describe(sp.items[i][1])} to {sp.items[i][0]}" for i in net)
        return (*(show(sp.states[k]) for k in machines), f"in flight: [{shown}]")
