"""Learned exit states (learning/navigation_learner.py exit_states, learning/clustering.py, issue #6)."""

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.model import HorizontalMode, TCPKind, VerticalMode
from hier_intent.navigation import EXIT_STATES_KEY, NavigationModel
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.matching import ModelArrays, kinematics_from_estimates, next_state_likelihood
from hier_intent.learning.clustering import EXIT_STD_H_MIN_M, exit_navigation_states
from hier_intent.learning.navigation_learner import NavigationModelLearner, exit_events

SEED = 11


def _reports(fid, east, north, alt, ve, vn):
    n = len(east)
    return pd.DataFrame({"flight_id": [fid] * n, "t": np.arange(n, dtype=float), "east_m": east,
                         "north_m": north, "alt_m": alt, "v_east_mps": ve, "v_north_mps": vn})


def test_exit_events_rule():
    ap = load_airport("thesis")
    R = ap.airspace_radius_m
    out = np.linspace(0.3 * R, 0.9 * R, 5)
    df = pd.concat([
        _reports("out", out, np.zeros(5), np.full(5, 900.0), np.full(5, 50.0), np.zeros(5)),   # leaves
        _reports("in", out[::-1], np.zeros(5), np.full(5, 900.0), np.full(5, -50.0), np.zeros(5)),  # inbound
        _reports("near", np.zeros(5), 0.4 * out, np.full(5, 300.0), np.zeros(5), np.full(5, 50.0)),  # < 0.5 R
    ], ignore_index=True)
    ev = exit_events(df, ap, 0.5)
    assert ev["flight_id"].tolist() == ["out"]
    assert ev["east_m"].iloc[0] == pytest.approx(0.9 * R)
    assert ev["t_change"].iloc[0] == 4.0 and ev["kind"].iloc[0] == TCPKind.GOAL.value
    assert len(exit_events(df, ap, 0.2)) == 2  # "near" ends at 0.36 R outbound
    with pytest.raises(ValueError, match="lack columns"):
        exit_events(df.drop(columns="v_east_mps"), ap)


def test_exit_navigation_states_clusters_and_spread():
    rng = np.random.default_rng(SEED)
    a = np.column_stack([rng.normal(15000, 500, 40), rng.normal(0, 500, 40), rng.normal(900, 100, 40)])
    b = np.column_stack([rng.normal(0, 20, 30), rng.normal(-15000, 20, 30), rng.normal(800, 5, 30)])
    states, lab = exit_navigation_states(np.vstack([a, b]), 2, np.random.default_rng(SEED), start_index=7)
    # ordered by bearing: east (90°) before south (180°)
    assert [s.name for s in states] == ["exit_0", "exit_1"] and [s.index for s in states] == [7, 8]
    assert all(s.kind == TCPKind.GOAL for s in states)
    assert np.all(lab[:40] == 7) and np.all(lab[40:] == 8)
    np.testing.assert_allclose(states[0].mean, a.mean(axis=0))
    assert np.sqrt(states[0].var_h) == pytest.approx(500, rel=0.2)
    assert np.sqrt(states[0].var_v) == pytest.approx(100, rel=0.3)
    assert states[1].var_h == pytest.approx(EXIT_STD_H_MIN_M ** 2)  # floored
    with pytest.raises(ValueError):
        exit_navigation_states(np.zeros((0, 3)), 2, np.random.default_rng(SEED))


@pytest.fixture(scope="module")
def learned():
    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 24, 0, np.random.default_rng(SEED))
    L = NavigationModelLearner(ap, preset="thesis", rng=SEED, n_clusters={TCPKind.TURN_START: 6, TCPKind.CLIMB_DESCENT_START: 4,
                                                          TCPKind.CLIMB_DESCENT_END: 4},
                               n_init=2, n_jobs=1, exit_states=3).fit(ds.reports)
    return ap, ds, L


def test_learner_adds_terminal_exit_states(learned, tmp_path):
    ap, ds, L = learned
    m = L.model_
    ex = m.exit_states
    rec = m.learner[EXIT_STATES_KEY]
    n_ev = len(exit_events(ds.reports, ap))
    assert n_ev > 0 and rec["n_events"] == n_ev and rec["k"] == 3
    assert ex.size == min(3, n_ev) and set(ex) <= set(m.goal_states)
    assert [m.states[e].name for e in ex] == rec["names"]
    P = m.transitions.toarray()
    for e in ex:
        assert P[e, e] == 1.0  # terminal: alg. 5 stops there
        assert P[:, e].sum() - P[e, e] > 0  # entered from the learned chain
        assert np.hypot(*m.states[e].mean[:2]) > 0.5 * ap.airspace_radius_m
    # every exiting training flight's sequence ends in an exit state
    last = {f: s[-1] for f, s in zip(L.sequence_flights_, L.sequences_)}
    ev_f = set(exit_events(ds.reports, ap)["flight_id"].astype(str))
    assert ev_f and all(last[f] in set(ex.tolist()) for f in ev_f)
    # file round trip keeps them; a model without the record has none
    m2 = NavigationModel.load(m.save(tmp_path / "m.json"))
    np.testing.assert_array_equal(m2.exit_states, ex)
    old = NavigationModel(m.states, m.transitions, m.initial, m.observation, m.airport,
                          learner={k: v for k, v in m.learner.items() if k != EXIT_STATES_KEY})
    assert old.exit_states.size == 0


def test_departing_aircraft_sees_an_exit_state_ahead(learned):
    ap, ds, L = learned
    m = L.model_
    ma = ModelArrays.from_model(m)
    e = int(m.exit_states[0])
    mu = m.states[e].mean
    u = mu[:2] / np.hypot(*mu[:2])
    pos = 0.75 * mu[:2]  # ~ 14 km out, flying away towards the exit, level
    kin = kinematics_from_estimates(np.array([[pos[0], 55 * u[0], 0, pos[1], 55 * u[1], 0]]),
                                    np.array([[mu[2], 0.0]]), [int(HorizontalMode.CV)], [int(VerticalMode.CH)])
    q = next_state_likelihood(ma, kin).log_q1[0]
    assert int(np.argmax(q)) in set(m.exit_states.tolist())
    assert q[e] > -0.5  # the exit straight ahead: bearing and path-angle terms ≈ 1


def test_exit_states_bad_input(learned):
    ap, ds, L = learned
    from hier_intent.inference.extraction import extract_mcps
    table = extract_mcps(ds.reports[ds.reports["flight_id"] == ds.reports["flight_id"].iloc[0]], ap)
    with pytest.raises(ValueError, match="MCPTable"):
        NavigationModelLearner(ap, preset="thesis", rng=SEED, exit_states=2).fit(table)
    with pytest.raises(ValueError, match="exit_states must be"):
        NavigationModelLearner(ap, preset="thesis", rng=SEED, exit_states=0).fit(ds.reports)


def test_no_exiting_flight_gives_no_exit_states(learned):
    ap, ds, L = learned
    ev_f = set(exit_events(ds.reports, ap)["flight_id"].astype(str))
    rep = ds.reports[~ds.reports["flight_id"].astype(str).isin(ev_f)]
    m = NavigationModelLearner(ap, preset="thesis", rng=SEED, n_clusters={TCPKind.TURN_START: 4, TCPKind.CLIMB_DESCENT_START: 3,
                                                          TCPKind.CLIMB_DESCENT_END: 3},
                               n_init=1, exit_states=3).fit(rep).model_
    assert m.exit_states.size == 0 and m.learner[EXIT_STATES_KEY]["n_events"] == 0
    assert len(m.goal_states) == len(ap.goal_states())


def test_paths_are_flown_up_to_their_first_exit_state():
    """hier_intent.inference.trajectory: an exit state marks leaving, not a waypoint (TrajectoryParams.fly_exit_states)."""
    import scipy.sparse as sp

    from hier_intent.model import NavigationState
    from hier_intent.inference.search import SearchParams, uninformed_search
    from hier_intent.inference.trajectory import TrajectoryParams, build_trajectories

    st = [NavigationState(0, TCPKind.TURN_START, np.array([0.0, 2000.0, 300.0]), 100.0 ** 2, 20.0 ** 2, "CT0"),
          NavigationState(1, TCPKind.GOAL, np.array([15000.0, 0.0, 300.0]), 500.0 ** 2, 50.0 ** 2, "exit_0")]
    P = sp.csr_array(np.array([[0.0, 1.0], [0.0, 1.0]]))
    args = (st, P, np.array([1.0, 0.0]), sp.identity(2, format="csr"), "thesis")
    with_ex = NavigationModel(*args, learner={EXIT_STATES_KEY: {"names": ["exit_0"]}})
    no_rec = NavigationModel(*args)
    assert with_ex.exit_states.tolist() == [1] and no_rec.exit_states.size == 0
    kin = kinematics_from_estimates(np.array([[0.0, 0.0, 0.0, 0.0, 50.0, 0.0]]), np.array([[300.0, 0.0]]),
                                    [int(HorizontalMode.CV)], [int(VerticalMode.CH)])  # northbound at the field
    la = np.array([0.0, 20.0, 100.0, 200.0])
    out = {}
    for name, m in (("ex", with_ex), ("rec", no_rec)):
        ma = ModelArrays.from_model(m)
        ps = uninformed_search(ma, np.array([[1.0, 0.0]]), kin.position, TrajectoryParams().speed(kin.speed),
                               SearchParams(p_min=0.5, t_max=1e5))
        assert ps.states[0, :2].tolist() == [0, 1]
        out[name] = build_trajectories(ma, ps, kin).positions(la)[0]
        out[name + "_fly"] = build_trajectories(ma, ps, kin, TrajectoryParams(fly_exit_states=True)).positions(la)[0]
    np.testing.assert_allclose(out["ex_fly"], out["rec"])   # flown like any state
    np.testing.assert_allclose(out["rec_fly"], out["rec"])  # no exit states: no effect
    np.testing.assert_allclose(out["ex"][:2], out["rec"][:2])  # same up to CT0 (2 km north at 50 m/s)
    assert out["ex"][3, 1] > 9000.0 and abs(out["ex"][3, 0]) < 1.0  # then on north, not east to the exit
    assert out["rec"][3, 0] > 4000.0
