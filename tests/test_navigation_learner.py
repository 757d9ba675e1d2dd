"""NavigationModelLearner (learning/navigation_learner.py), `hier-intent learn` and the model figure."""

from pathlib import Path

import numpy as np
import pytest

from hier_intent.airports import load_airport
from hier_intent.cli import main
from hier_intent.io import read_trajair, write_dataset
from hier_intent.model import TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.plotting import plot_navigation_model
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.extraction import extract_mcps, mcp_sequences
from hier_intent.inference.hmm import log_likelihood
from hier_intent.learning.navigation_learner import NavigationModelLearner

SEED = 5
FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
METRIC_KEYS = {"n_states", "branching_factor", "em_iterations", "log_likelihood_full", "log_likelihood_pruned"}


@pytest.fixture(scope="module")
def data():
    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 30, 30, np.random.default_rng(SEED))
    table = extract_mcps(ds.reports, ap, n_jobs=2)
    return ap, ds, table


@pytest.fixture(scope="module")
def em_fit(data):
    ap, ds, table = data
    return NavigationModelLearner(ap, preset="thesis", rng=np.random.default_rng(SEED)).fit(table, description="test")


def test_em_learner_end_to_end(data, em_fit, tmp_path):
    ap, ds, table = data
    L = em_fit
    m = L.model_
    goals = ap.goal_states()
    assert m.n_states == 11 + 7 + 6 + len(goals)  # thesis k ∪ goal states of the airport
    assert [m.states[i].name for i in m.goal_states] == [g.name for g in goals]
    assert m.branching_factor < m.n_states and L.branching_factor_ == m.branching_factor
    assert L.loglik_pruned_ >= L.loglik_full_ - 1e-6 * abs(L.loglik_full_)  # thesis: pruned ≥ full
    assert np.all(np.diff(L.hmm_.loglik_history_full_) >= -1e-8 * abs(L.loglik_full_))
    assert set(L.metrics()) == METRIC_KEYS and L.metrics()["n_states"] == m.n_states
    assert L.n_iter_ == L.hmm_.n_iter_ >= 2
    # the returned model reproduces the pruned log-likelihood on the training sequences
    assert L.score() == pytest.approx(L.loglik_pruned_, rel=1e-9)
    assert np.all(np.isfinite(log_likelihood(m.initial, m.transitions, m.observation, L.sequences_)))
    # the sequences are the table's matched labels
    assert sum(map(len, L.sequences_)) == sum(map(len, mcp_sequences(table, m)))
    # observation model: block-diagonal by kind (an MCP's kind is observed exactly)
    O = m.observation.toarray()
    kinds = np.array([k.value for k in m.kinds])
    assert np.all(O[kinds[:, None] != kinds[None, :]] == 0)
    # data summary and settings in the file
    ds_ = m.data_summary
    assert ds_["flights"] == 60 and ds_["source"] == "test" and ds_["hours"] > 0
    assert ds_["mcps"]["CV->CT"] == table.counts()["CV->CT"]
    assert m.learner["method"] == "em" and m.learner["n_clusters"] == {"CV->CT": 11, "CH->CD": 7, "CD->CH": 6}
    assert len(L.curve_[TCPKind.TURN_START]["k"]) == 20
    # save → load is exact
    p = m.save(tmp_path / "model.json")
    back = NavigationModel.load(p)
    assert (back.transitions != m.transitions).nnz == 0
    np.testing.assert_array_equal(back.means, m.means)
    np.testing.assert_array_equal(back.initial, m.initial)


def test_unobserved_goal_states_are_terminal(data, em_fit):
    ap, ds, table = data
    m = em_fit.model_
    seen = set(np.concatenate(em_fit.sequences_).tolist())
    unseen = [g for g in m.goal_states if g not in seen]
    assert [m.states[g].name for g in unseen] == m.data_summary["unobserved_goal_states"]
    P = m.transitions.toarray()
    for g in unseen:
        assert P[g, g] == 1.0 and P[:, g].sum() == 1.0 and m.initial[g] == 0.0
    # restrict the data to flights that never reach threshold_09: that goal becomes unobserved
    g09 = m.state_index("threshold_09")
    keep = [f for f, s in zip(em_fit.sequence_flights_, em_fit.sequences_) if g09 not in s]
    sub = type(table)(table.frame[table.frame["flight_id"].isin(keep)], table.flights, table.airport, table.config)
    L = NavigationModelLearner(ap, preset="thesis", rng=1).fit(sub)
    assert "threshold_09" in L.model_.data_summary["unobserved_goal_states"]
    i = L.model_.state_index("threshold_09")
    assert L.model_.successors(i)[0].tolist() == [i]


def test_deterministic_given_the_seed(data, em_fit):
    ap, ds, table = data
    again = NavigationModelLearner(ap, preset="thesis", rng=np.random.default_rng(SEED)).fit(table, description="test")
    a, b = em_fit.model_, again.model_
    assert (a.transitions != b.transitions).nnz == 0
    np.testing.assert_array_equal(a.means, b.means)
    other = NavigationModelLearner(ap, preset="thesis", rng=np.random.default_rng(SEED + 1)).fit(table)
    assert other.model_.n_states == a.n_states  # another k-means draw, same structure sizes
    # from reports (extraction inside) = from the extracted table
    direct = NavigationModelLearner(ap, preset="thesis", rng=np.random.default_rng(SEED), n_jobs=1).fit(ds.reports, "test")
    assert (direct.model_.transitions != a.transitions).nnz == 0


def test_auto_k_and_explicit_k(data):
    ap, ds, table = data
    L = NavigationModelLearner(ap, preset="thesis", rng=2, n_clusters="auto").fit(table)
    assert L.clustering_.n_clusters_ == L.clustering_.auto_k_
    assert L.model_.learner["seed"] == 2
    k = {TCPKind.TURN_START: 4, TCPKind.CLIMB_DESCENT_START: 3, TCPKind.CLIMB_DESCENT_END: 2}
    L = NavigationModelLearner(ap, preset="thesis", rng=2, n_clusters=k).fit(table)
    assert L.model_.n_states == 9 + len(ap.goal_states())


SMALL_K = {TCPKind.TURN_START: 4, TCPKind.CLIMB_DESCENT_START: 3, TCPKind.CLIMB_DESCENT_END: 3}


@pytest.fixture(scope="module")
def tiny(data):
    """The first 25 flights' MCPs (keeps the Pyro fits to a few seconds)."""
    ap, ds, table = data
    ids = table.flights["flight_id"].iloc[:25]
    return type(table)(table.frame[table.frame["flight_id"].isin(ids)], table.flights.iloc[:25], table.airport,
                       table.config)


def test_pyro_map_fit(data, tiny):
    ap = data[0]
    em = NavigationModelLearner(ap, preset="thesis", rng=3, n_clusters=SMALL_K, tol=1e-9, max_iter=3000).fit(tiny)
    L = NavigationModelLearner(ap, preset="thesis", rng=3, n_clusters=SMALL_K, method="pyro-map", map_steps=30).fit(tiny)
    np.testing.assert_array_equal(L.model_.means, em.model_.means)  # same k-means draws
    # MAP (flat priors = maximum likelihood) climbs far above the uniform start, to a local
    # optimum near EM's (HMM likelihoods are multimodal: not necessarily the same one)
    start = em.hmm_.loglik_history_full_[0]
    assert L.loglik_full_ > start + 0.5 * (em.loglik_full_ - start)
    assert L.loglik_full_ == pytest.approx(em.loglik_full_, rel=0.05)
    assert L.loglik_pruned_ >= L.loglik_full_ - 1e-3 * abs(L.loglik_full_)
    assert L.model_.learner["method"] == "pyro-map" and L.model_.branching_factor < L.model_.n_states
    it = L.model_.learner["iterations"]
    assert L.n_iter_ == it["map_loss_evaluations"] + it["pruned_em"]


def test_pyro_vi_gives_a_sparse_supported_structure(data, tiny):
    ap = data[0]
    L = NavigationModelLearner(ap, preset="thesis", rng=3, n_clusters=SMALL_K, method="pyro-vi", vi_steps=40).fit(tiny)
    m = L.model_
    vi = m.learner["vi"]
    assert len(vi["transition_sd"]) == m.transitions.nnz == len(vi["transition_interval_90"][0])
    lo, hi = np.array(vi["transition_interval_90"])
    assert np.all(lo <= m.transitions.data + 1e-12) and np.all(m.transitions.data <= hi + 1e-12)
    # every training flight stays possible under the sparse structure
    assert np.all(np.isfinite(log_likelihood(m.initial, m.transitions, m.observation, L.sequences_)))
    assert m.branching_factor < m.n_states and np.isfinite(L.loglik_pruned_)
    assert L.em_ is not None and L.n_iter_ == L.em_.n_iter_


def test_learner_bad_input(data):
    ap, ds, table = data
    with pytest.raises(ValueError, match="method"):
        NavigationModelLearner(ap, preset="thesis", rng=1, method="gibbs").fit(table)
    with pytest.raises(ValueError, match="rng"):
        NavigationModelLearner(ap, preset="thesis", rng=None).fit(table)
    with pytest.raises(ValueError, match="airport"):
        NavigationModelLearner("KBTP", rng=1, preset="thesis").fit(table)
    with pytest.raises(ValueError, match="prune_threshold"):
        NavigationModelLearner(ap, preset="thesis", rng=1, prune_threshold=0.0).fit(table)
    with pytest.raises(ValueError, match="not fitted"):
        NavigationModelLearner(ap, preset="thesis", rng=1).metrics()


def test_cli_learn_end_to_end(data, tmp_path, capsys):
    ap, ds, table = data
    d = write_dataset(tmp_path / "sim", ds.reports, ds.truth, ds.meta)
    out, fig = tmp_path / "m" / "model.json", tmp_path / "nav.png"
    rc = main(["learn", "--data", str(d), "--out", str(out), "--seed", str(SEED), "--n-jobs", "1",
               "--figure", str(fig), "--quiet", "--preset", "thesis"])
    msg = capsys.readouterr().out.strip()
    assert rc == 0 and len(msg.splitlines()) == 1
    assert "28 states" in msg and "branching factor" in msg and "log-likelihood" in msg
    m = NavigationModel.load(out)
    assert m.airport == "thesis" and m.n_states == 28 and m.data_summary["source"] == str(d)
    assert fig.stat().st_size > 50_000
    # same seed, same data: the same model as the library call (extraction independent of n_jobs)
    L = NavigationModelLearner(ap, preset="thesis", rng=SEED).fit(table)
    assert (L.model_.transitions != m.transitions).nnz == 0


def test_cli_learn_bad_input(tmp_path, capsys):
    assert main(["learn", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no such file" in err
    assert main(["learn", "--data", str(FIXTURE), "--out", str(tmp_path / "m.json"), "--k", "3,x"]) == 2
    assert "--k" in capsys.readouterr().err
    assert main(["learn", "--data", str(FIXTURE), "--out", str(tmp_path / "m.txt")]) == 2
    assert ".json" in capsys.readouterr().err
    assert main(["learn", "--data", str(FIXTURE), "--out", str(tmp_path / "m.json"), "--n-jobs", "0"]) == 2


def test_cli_learns_trajair_fixture_at_kbtp(tmp_path, capsys):
    out = tmp_path / "kbtp.json"
    rc = main(["learn", "--data", str(FIXTURE), "--airport", "KBTP", "--out", str(out), "--k", "auto",
               "--n-jobs", "1", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    m = NavigationModel.load(out)
    assert m.airport == "KBTP"
    assert m.data_summary["extraction"]["estimator"]["horizontal_measurement"] == "pos"  # position-only
    assert m.data_summary["flights"] == len(read_trajair(FIXTURE)["flight_id"].unique())
    assert m.branching_factor < m.n_states
    # the fixture never lands on 08: its goals are kept, as terminal states
    assert "threshold_08" in m.data_summary["unobserved_goal_states"]


def test_plot_navigation_model(em_fit, data, tmp_path):
    ap, ds, table = data
    fig = plot_navigation_model(em_fit.model_, ap, tmp_path / "f.png", tracks=ds.reports, max_tracks=20)
    assert len(fig.axes) == 4
    assert (tmp_path / "f.png").stat().st_size > 50_000
    with pytest.raises(ValueError, match="min_transition"):
        plot_navigation_model(em_fit.model_, ap, tmp_path / "g.png", min_transition=0.0)


def test_behavior_filters_learn_from_complying_flights(data):
    """goal-events keeps flights with a goal event (airport operations); self-training re-learns
    on the flights its classifier calls complying; the inference settings go into the model."""
    from hier_intent.inference.matching import ModelArrays

    ap, ds, table = data
    ops = {f for f in table.flights["flight_id"].astype(str) if f.startswith("ops")}
    with_goal = set(table.goal_events()["flight_id"].astype(str))
    G = NavigationModelLearner(ap, preset="thesis", rng=1, n_clusters=SMALL_K, behavior_filter="goal-events",
                               inference={"match_gate_sigma": 3.0, "no_history_resets": True}).fit(table)
    kept = set(G.training_flights_)
    assert kept == with_goal and len(kept) >= 10
    assert len(kept & ops) / len(kept) >= 0.9  # random flights rarely cross a runway threshold's gate
    rec = G.model_.learner
    assert rec["goal_event_filter"]["n_flights_kept"] == len(kept) and rec["behavior_filter"] == "goal-events"
    ma = ModelArrays.from_model(G.model_)
    assert ma.log_q0_min == -4.5 and ma.no_history_resets
    assert G.model_.data_summary["training_flights"] == len(kept)
    # self-training classifies the training flights' reports (needs the reports table)
    with pytest.raises(ValueError, match="reports table"):
        NavigationModelLearner(ap, preset="thesis", rng=1, behavior_filter="self-training").fit(table)
    with pytest.raises(ValueError, match="behavior_filter"):
        NavigationModelLearner(ap, preset="thesis", rng=1, behavior_filter="labels").fit(table)
    S = NavigationModelLearner(ap, preset="thesis", rng=1, n_clusters=SMALL_K, behavior_filter="self-training", self_training_iter=1,
                               inference={"match_gate_sigma": 3.0, "no_history_resets": True}).fit(ds.reports)
    st = S.model_.learner["self_training"]
    assert st["rounds"][0]["start"] == "goal-event flights" and st["n_flights_all"] == table.n_flights
    kept_s = set(S.training_flights_)
    assert st["n_flights_kept"] == len(kept_s) > 0
    assert len(kept_s & ops) / len(kept_s) > len(ops) / table.n_flights  # purer than the whole training set
