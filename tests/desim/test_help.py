"""The help protocol in the engine (seed Section IV, VI.A.2): Figure 5, the
eq. (5) acceptance rule, the MovingToWaypoint oscillation, and bounded episodes."""

from __future__ import annotations

import numpy as np
import pytest

import desim.radio as radio
from desim import simulate
from protocol import messages as m
from scenarios import load


def test_paper_fig5_elects_a_helper_and_beats_no_help() -> None:
    """The seed's story (VI.A.2): one request, both healthy vehicles respond, one Offer,
    one election, a lower final cost."""
    res = simulate(load("paper-fig5"))
    run = res.run
    assert run["episodes_started"] == 1
    assert run["episodes_succeeded"] == 1
    assert run["helpers_elected"] == 1
    msgs = res.messages[res.messages["copy"] == 0]
    req = msgs[msgs["kind"] == "Request"]
    assert len(req) == 2 and req["t_send"].nunique() == 1  # one broadcast, one per peer
    assert (msgs["kind"] == "Response").sum() == 2
    assert (msgs["kind"] == "Offer").sum() == 1 and (msgs["kind"] == "Accept").sum() == 1
    assert run["final_cost"] < 0.95 * run["no_help_final_cost"], run
    # The negotiation happened as in Figure 2: Request broadcast, Responses, an Offer,
    # an Accept, and the helper in MovingToWaypoint.
    kinds = set(res.messages["kind"])
    assert {"Request", "Response", "Offer", "Accept"} <= kinds
    tr = res.events[res.events["kind"] == "transition"]
    assert (tr["to_state"] == "MovingToWaypoint").any()


@pytest.mark.parametrize("variant", ["paper", "hardened"])
def test_helpers_accept_only_offers_eq5_says_are_better(
    variant: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every Offer a helper received, with J_ij from the Offer and its own J_ji: it went
    to MovingToWaypoint / sent Accept only if J_ij < J_ji (seed Section IV)."""
    seen: list[tuple[float, float, bool]] = []
    feed = radio.ProtocolDriver.feed

    def spy(self, event):  # type: ignore[no-untyped-def]
        before = self.state
        feed(self, event)
        if isinstance(event, m.Received) and isinstance(event.message, m.Offer):
            if before.j_ji is not None:
                accepted = self.state.role_state != before.role_state and self.state.role_state in (
                    "MovingToWaypoint",
                    "WaitingConfirm",
                )
                seen.append((event.message.j_ij, before.j_ji, accepted))

    monkeypatch.setattr(radio.ProtocolDriver, "feed", spy)
    for seed in range(3):
        simulate(load("paper-fig5", [f"protocol.variant='{variant}'"]), seed=seed, baseline=False)
    assert any(acc for _, _, acc in seen)
    for j_ij, j_ji, acc in seen:
        if acc:
            assert j_ij < j_ji


def test_fixed_wait_oscillates_and_near_goal_exit_reduces_it() -> None:
    """Seed VI.A.2: with MovingToWaypoint as a fixed 10 s wait the fleet swings between
    configurations (cost goes up again after a help move, more helpers are sent), and
    leaving the state near the goal removes or reduces it.  Measured on paper-fig5-churn
    (re-requests every 2 s; paper-fig5 asks once and sends one helper)."""
    fixed = simulate(load("paper-fig5-churn"), baseline=False)
    near = simulate(load("paper-fig5-churn", ["protocol.exit_on_waypoint=true"]), baseline=False)

    def rebound(res) -> float:
        cost = res.timeseries.groupby("t")["cost"].first().to_numpy()
        low = np.minimum.accumulate(cost)
        return float(np.max(cost - low))  # largest rise above the best cost so far

    # Measured: the cost rises 0.042 above its best with the fixed wait, 0.018 with the
    # near-goal exit; 5 helpers are sent against 3; both end in the same configuration.
    assert rebound(fixed) > 5e-3
    assert rebound(near) < 0.6 * rebound(fixed)
    assert near.run["helpers_elected"] < fixed.run["helpers_elected"]
    assert near.run["final_cost"] <= fixed.run["final_cost"] + 1e-6


@pytest.mark.parametrize("variant", ["paper", "hardened"])
def test_every_episode_ends_under_loss_and_latency(variant: str) -> None:
    """With loss, duplication and slow links no vehicle waits forever: each vehicle's
    time in a waiting state stays below its timeout plus one sensing period."""
    sc = load(
        "paper-fig5",
        [
            f"protocol.variant='{variant}'",
            "network.loss=0.3",
            "network.duplication=0.1",
            "network.latency={kind='exponential', base=0.05, mean=0.3}",
            "timing.duration=40",
        ],
    )
    timeouts = {
        "WaitingResponse": sc.protocol.response_timeout,
        "WaitingReply": sc.protocol.reply_timeout,
        "WaitingOffer": sc.protocol.offer_timeout,
        "MovingToWaypoint": sc.protocol.waypoint_timeout,
        "WaitingConfirm": sc.protocol.confirm_timeout,
    }
    for seed in range(3):
        res = simulate(sc, seed=seed, baseline=False)
        tr = res.events[res.events["kind"] == "transition"].sort_values("seq")
        for _, g in tr.groupby("vehicle"):
            times, states = g["t"].to_numpy(), g["to_state"].to_numpy()
            for k in range(len(g)):
                limit = timeouts.get(states[k])
                if limit is None:
                    continue
                end = times[k + 1] if k + 1 < len(g) else sc.timing.duration
                if k + 1 == len(g) and end - times[k] <= limit + 0.2:
                    continue
                assert end - times[k] <= limit + 0.2, (seed, states[k], times[k], end)
