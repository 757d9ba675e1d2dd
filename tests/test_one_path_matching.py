"""One code path per step (issue #14 §3): the learner's offline observations are the tracker's.

Thesis alg. 2 (navigation-state matching) and the goal-event rule each exist once
(:func:`hier_intent.inference.matching.match_states`, :func:`hier_intent.inference.matching.goal_crossings`);
offline (:func:`hier_intent.inference.extraction.extract_mcps` + :func:`~hier_intent.inference.extraction.label_mcps`,
what the learner's sequences are made of) and online (:class:`hier_intent.inference.tracker.IntentTracker`)
both call them. These tests run both paths on the same estimated tracks and pin identical
observations: the same MCPs at the same change times and positions, the same matched states,
the same goal events.
"""

import numpy as np
import pytest

from hier_intent.airports import load_airport
from hier_intent.model import KIND_CODES, TCPKind
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.extraction import (
    detect_goal_events,
    estimator_config_for,
    extract_mcps,
    label_mcps,
)
from hier_intent.inference.matching import (
    LOG_Q0_MIN,
    NO_GATE,
    GateArrays,
    ModelArrays,
    goal_crossings,
    goal_gates,
    match_navigation_states,
    match_states,
)
from hier_intent.inference.tracker import IntentTracker, stream_reports

SEED = 77
GOAL = KIND_CODES[TCPKind.GOAL]


@pytest.fixture(scope="module")
def setup():
    """A model learned on simulated operations, and a few other flights (operations and random
    flights) with their estimator configuration."""
    from hier_intent.learning.navigation_learner import NavigationModelLearner

    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 8, 3, np.random.default_rng(SEED))
    rep = ds.reports
    ids = list(dict.fromkeys(rep["flight_id"]))
    train = [f for f in ids if f.startswith("ops")][:5]
    model = NavigationModelLearner(ap, np.random.default_rng(SEED), n_clusters={
        TCPKind.TURN_START: 4, TCPKind.CLIMB_DESCENT_START: 3, TCPKind.CLIMB_DESCENT_END: 3},
        n_init=2).fit(rep[rep["flight_id"].isin(train)]).model_
    test = rep[~rep["flight_id"].isin(train)].reset_index(drop=True)
    return ap, model, test, estimator_config_for(test)


def online_observations(model, reports, config):
    """Every observation the tracker makes: (flight, kind code, t_change, position, state)."""
    trk = IntentTracker(model, config, search=False)
    obs = []
    for _k, fids, upd in stream_reports(trk, reports):
        o = upd.observations
        for j in range(len(o.row)):
            obs.append((fids[o.row[j]], int(o.kind[j]), float(o.t_change[j]), o.position[j].copy(), int(o.state[j])))
    return trk, obs


def offline_observations(model, reports, config, log_q0_min):
    """The same from the learner's path: extract_mcps rows (no at-start MCPs) labelled by label_mcps."""
    rec = model.learner
    table = extract_mcps(reports, model.airport, config=config, warmup_s=rec["warmup_s"])
    f = table.frame[~table.frame["at_start"]].reset_index(drop=True)
    labels, _ = label_mcps(f, model, log_q0_min)
    kind = f["kind"].map({k.value: c for k, c in KIND_CODES.items()}).to_numpy()
    pos = f[["east_m", "north_m", "alt_m"]].to_numpy(float)
    return [(f.at[i, "flight_id"], int(kind[i]), float(f.at[i, "t_change"]), pos[i], int(labels[i]))
            for i in range(len(f))]


def by_key(obs):
    return {(o[0], o[1], o[2]): o for o in obs}


def test_offline_labels_are_the_online_matches_on_one_estimated_track(setup):
    ap, model, test, cfg = setup
    # one estimated track: the test flight with the most MCPs
    counts = extract_mcps(test, ap, config=cfg).frame.groupby("flight_id").size()
    fid = counts.idxmax()
    track = test[test["flight_id"] == fid]
    trk, online = online_observations(model, track, cfg)
    gate = trk.ma.log_q0_min
    offline = offline_observations(model, track, cfg, gate)
    assert len(offline) >= 8 and sum(o[1] == GOAL for o in offline) >= 1
    on, off = by_key(online), by_key(offline)
    # the same observations (MCPs at the same change times, goal events at the same crossing times) ...
    assert sorted(on) == sorted(off)
    for key, o in off.items():
        if o[1] != GOAL:  # ... the MCPs at the same 3-D position (both planes' estimates at k_c) ...
            np.testing.assert_allclose(on[key][3], o[3], rtol=0, atol=1e-9)
        assert on[key][4] == o[4], key  # ... and the same matched state
    assert sum(o[4] >= 0 for o in offline) >= 6
    # the learner labels without a gate: the same state wherever the gated matcher finds one
    learner = by_key(offline_observations(model, track, cfg, NO_GATE))
    assert all(learner[k][4] == o[4] for k, o in off.items() if o[4] >= 0)


def test_offline_and_online_observations_agree_on_every_flight(setup):
    """The same on every test flight, operations and random flights, batched through the tracker."""
    ap, model, test, cfg = setup
    trk, online = online_observations(model, test, cfg)
    offline = offline_observations(model, test, cfg, trk.ma.log_q0_min)
    on, off = by_key(online), by_key(offline)
    assert sorted(on) == sorted(off)
    assert [on[k][4] for k in sorted(off)] == [off[k][4] for k in sorted(off)]
    assert len({k[0] for k in off}) == test["flight_id"].nunique()


def test_goal_events_offline_are_the_online_crossings(setup):
    """extract_mcps' goal events (detect_goal_events over a whole track) are the goal events the
    tracker finds pair by pair (goal_crossings with its goal_last memory): same gates, same times."""
    ap, model, test, cfg = setup
    trk, online = online_observations(model, test, cfg)
    table = extract_mcps(test, ap, config=cfg)
    ge = table.goal_events()
    offline = sorted(zip(ge["flight_id"], ge["goal"], ge["t_change"]))
    names = trk.ma.names
    got = sorted((o[0], names[o[4]], o[2]) for o in online if o[1] == GOAL)
    assert len(offline) >= 3
    assert got == offline  # exact crossing times: one interpolation


def jittery_arrival(ap):
    """A synthetic arrival over runway 27's threshold that crosses it three times (estimate
    jitter: forward, back, forward within a few seconds), then again 40 s later on a go-around."""
    end = ap.runway_end("27")
    d = end.direction
    t = np.arange(0.0, 80.0)
    s = -600.0 + 30.0 * t
    s[20:24] = [-5.0, 3.0, -2.0, 25.0]  # forward at 20–21, back at 21–22, forward at 22–23
    s[60:] = -5.0 + 30.0 * (t[60:] - 60.0) - 900.0 * (t[60:] < 61)  # a second approach, crossing at 61
    pos = np.column_stack([end.threshold[0] + s * d[0], end.threshold[1] + s * d[1], np.full(t.size, 15.0)])
    vel = np.column_stack([np.full(t.size, 30.0 * d[0]), np.full(t.size, 30.0 * d[1]), np.zeros(t.size)])
    return t, pos, vel


def test_goal_rule_offline_equals_the_online_recursion_with_separation():
    """detect_goal_events (all pairs of a track at once) equals goal_crossings applied pair by pair
    with the tracker's memory of each gate's last event (min_separation_s), jitter included."""
    ap = load_airport("thesis")
    gates = goal_gates(ap)
    ga = GateArrays.from_gates(gates)
    t, pos, vel = jittery_arrival(ap)
    offline = [(e["goal"], e["t_change"], e["t_detect"]) for e in detect_goal_events(t, pos, vel, gates)]
    last = np.full((1, ga.n_gates), -np.inf)
    online = []
    for k in range(1, len(t)):
        cr = goal_crossings(ga, t[k - 1:k], pos[k - 1:k], vel[k - 1:k], t[k:k + 1], pos[k:k + 1], vel[k:k + 1],
                            np.ones(1, bool), last)
        last[cr.event] = cr.t[cr.event]
        online += [(ga.names[g], float(cr.t[0, g]), float(t[k])) for g in np.flatnonzero(cr.event[0])]
    assert online == offline
    # the first crossing counts, the jitter 1–2 s later does not, the go-around 40 s later does
    assert [o[0] for o in offline] == ["threshold_27", "threshold_27"]
    assert offline[0][1] == pytest.approx(20.0 + 5.0 / 8.0) and offline[1][1] == pytest.approx(60.0 + 905.0 / 930.0)


def test_match_states_is_the_model_matcher_with_its_gate():
    """label_mcps, match_navigation_states and match_states are one rule: alg. 2 with a gate."""
    from hier_intent.faa_pattern import faa_pattern_model

    model = faa_pattern_model("thesis")
    ma = ModelArrays.from_model(model)
    rng = np.random.default_rng(SEED)
    S = ma.n_states
    pos = ma.means[rng.integers(0, S, 200)] + rng.normal(0.0, 1.0, (200, 3)) * np.sqrt(
        np.column_stack([ma.var_h, ma.var_h, ma.var_v]))[rng.integers(0, S, 200)] * 8.0
    kind = rng.integers(0, 3, 200)
    for gate in (LOG_Q0_MIN, -2.0, NO_GATE):
        a = match_navigation_states(ma, pos, kind, gate)
        b = match_states(ma.means, ma.var_h, ma.var_v, ma.kind, pos, kind, gate)
        assert np.array_equal(a.state, b.state) and np.array_equal(a.log_q0, b.log_q0)
    gated = match_navigation_states(ma, pos, kind, -2.0).state
    free = match_navigation_states(ma, pos, kind, NO_GATE).state
    assert (gated == -1).sum() > 0 and np.all((gated == -1) | (gated == free))  # a gate only removes matches
    # no state of the kind: "none" even without a gate; a non-finite position: "none"
    no_kind = match_states(ma.means[:1], ma.var_h[:1], ma.var_v[:1], ma.kind[:1], pos[:2], [ma.kind[0] + 1] * 2,
                           NO_GATE)
    assert no_kind.state.tolist() == [-1, -1]
    assert match_states(ma.means, ma.var_h, ma.var_v, ma.kind, [[np.nan, 0.0, 0.0]], [0], NO_GATE).state.tolist() == [-1]
