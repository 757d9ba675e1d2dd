"""The tracker with a context prior (issue #16): NoContext / no prior is today's tracker bit for
bit on the committed TrajAir fixture; with a tilt, P(s(1)) is the prior-weighted one and the
paths are those of the aircraft's explicitly tilted chain; a flight's result never depends on
the other flights of the call; the context is kept per aircraft."""

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp

from hier_intent.inference.context_tilt import report_context, tracker_prior
from hier_intent.inference.matching import ModelArrays
from hier_intent.inference.search import search_paths
from hier_intent.inference.tracker import IntentTracker, predict_reports, stream_reports
from hier_intent.io import read_trajair
from hier_intent.learning.navigation_learner import NavigationModelLearner
from hier_intent.model import TCPKind
from hier_intent.priors import CONTEXT_PRIOR_KEY, ContextPrior, FunctionPrior, NoContext, register_prior

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"


@register_prior
class LogLinearStub(ContextPrior):
    """A saveable test prior: destination log-weights x · c."""

    kind = "test-tracker-stub"

    def __init__(self, feature_names, n_states, n_goals=0, c=None):
        super().__init__(feature_names, n_states, n_goals)
        self.c = np.zeros(n_states) if c is None else np.asarray(c, float)

    def state_log_weights(self, X):
        return self.check_features(X)[:, :1] * self.c

    def params_dict(self):
        return {"c": self.c.tolist()}

    @classmethod
    def from_params(cls, feature_names, n_states, n_goals, params):
        return cls(feature_names, n_states, n_goals, params["c"])
KEY = ["flight_id", "t", "path", "lookahead_s"]


@pytest.fixture(scope="module")
def trajair():
    reports = read_trajair(FIXTURE)
    learner = NavigationModelLearner("KBTP", rng=3, preset="thesis", n_init=2, n_jobs=1, n_clusters={
        TCPKind.TURN_START: 3, TCPKind.CLIMB_DESCENT_START: 2, TCPKind.CLIMB_DESCENT_END: 2})
    model = learner.fit(reports).model_
    ids = reports["flight_id"].unique()[:2]
    sub = reports[reports["flight_id"].isin(ids)].groupby("flight_id", sort=False).head(100).reset_index(drop=True)
    return model, sub


def linear_prior(model) -> FunctionPrior:
    """w(x) = x · c with a fixed random c over the states (a log-linear tilt by one feature x)."""
    c = np.random.default_rng(16).normal(0.0, 1.5, model.n_states)
    return FunctionPrior(["x"], model.n_states, len(model.goal_states), states=lambda X: X[:, :1] * c)


def contexts(sub) -> pd.DataFrame:
    ids = sub["flight_id"].astype(str).unique()
    return pd.DataFrame({"x": np.linspace(-1.0, 1.5, len(ids))}, index=ids)


def _predict(model, reports, **kw):
    out = predict_reports(model, reports, lookahead_s=[30.0, 120.0], every=10, **kw)
    return out.sort_values(KEY, kind="stable").reset_index(drop=True)


@pytest.fixture(scope="module")
def plain(trajair):
    model, sub = trajair
    return _predict(model, sub)


def test_no_context_is_todays_tracker(trajair, plain):
    model, sub = trajair
    base = plain
    none = _predict(model, sub, prior=NoContext(model.n_states, len(model.goal_states), ["x"]),
                    context=contexts(sub))
    pd.testing.assert_frame_equal(base, none, check_exact=True)
    assert tracker_prior(model) is None  # a model without a prior: none


def explicit_arrays(ma: ModelArrays, w) -> ModelArrays:
    P = ma.P * np.exp(w)[None, :]
    P /= P.sum(axis=1, keepdims=True)
    return ModelArrays.from_model(dataclasses.replace(ma.model, transitions=sp.csr_array(P)))


def test_tilted_tracker_is_the_explicit_chain(trajair):
    """In lockstep with the context-free tracker: same classification, P(s(1)) ∝ P(s(1)) e^w, and the
    paths of a search on the aircraft's explicitly tilted P_x (one aircraft at a time)."""
    model, sub = trajair
    prior = linear_prior(model)
    X = contexts(sub)
    plain, tilted = IntentTracker(model), IntentTracker(model, prior=prior)
    tilted.set_context(X.index, X)
    w = prior.state_log_weights(X.to_numpy())
    row = {f: i for i, f in enumerate(X.index)}
    explicit = {f: explicit_arrays(tilted.ma, w[row[f]]) for f in X.index}
    n_checked = 0
    for (k, fids, a), (_, _, b) in zip(stream_reports(plain, sub), stream_reports(tilted, sub)):
        np.testing.assert_array_equal(a.behavior.behavior, b.behavior.behavior)
        wi = w[[row[f] for f in fids]]
        want = a.p_next * np.exp(wi)
        want = np.divide(want, want.sum(axis=1, keepdims=True), out=np.zeros_like(want),
                         where=want.sum(axis=1, keepdims=True) > 0)
        np.testing.assert_allclose(b.p_next, want, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(b.p_next.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        if k % 10:
            continue
        act = b.valid & (b.behavior.behavior == 1)
        V = tilted.config.trajectory.speed(b.kinematics.speed)
        for i in np.flatnonzero(act):
            ref = search_paths(explicit[fids[i]], b.p_next[i:i + 1], b.kinematics.position[i:i + 1], V[i:i + 1],
                               tilted.config.search)
            lo, hi = b.paths.offsets[i], b.paths.offsets[i + 1]
            assert hi - lo == len(ref)
            np.testing.assert_allclose(b.paths.probability[lo:hi], ref.probability, rtol=1e-9)
            L = ref.states.shape[1]
            np.testing.assert_array_equal(b.paths.states[lo:hi, :L], ref.states)
            n_checked += 1
    assert n_checked > 5


def test_flight_result_does_not_depend_on_the_batch(trajair, plain):
    model, sub = trajair
    prior = linear_prior(model)
    X = contexts(sub)
    both = _predict(model, sub, prior=prior, context=X)
    f = X.index[1]
    alone = _predict(model, sub[sub["flight_id"].astype(str) == f], prior=prior, context=X)
    mine = both[both["flight_id"].astype(str) == f].reset_index(drop=True)
    pd.testing.assert_frame_equal(mine, alone, check_exact=False, rtol=1e-9)
    assert not plain.equals(both)  # the tilt changes the predictions


def test_context_is_kept_per_aircraft_and_read_from_reports(trajair):
    model, sub = trajair
    prior = linear_prior(model)
    X = contexts(sub)
    with_cols = sub.assign(x=sub["flight_id"].astype(str).map(X["x"]))
    pd.testing.assert_frame_equal(_predict(model, with_cols, prior=prior), _predict(model, sub, prior=prior, context=X))
    with pytest.raises(ValueError, match="needs report column.*x"):
        report_context(sub, prior)
    # context given once, at the first update, is used by the later ones
    a, b = IntentTracker(model, prior=prior), IntentTracker(model, prior=prior)
    f = X.index[0]
    g = sub[sub["flight_id"].astype(str) == f].head(40)
    for j, r in enumerate(g.itertuples()):
        kw = {"context": [[X.loc[f, "x"]]]} if j == 0 else {}
        ua = a.update([f], r.t, [r.east_m], [r.north_m], [r.alt_m], [r.v_east_mps], [r.v_north_mps], **kw)
        ub = b.update([f], r.t, [r.east_m], [r.north_m], [r.alt_m], [r.v_east_mps], [r.v_north_mps],
                      context=[[X.loc[f, "x"]]])
        np.testing.assert_array_equal(ua.p_next, ub.p_next)
    with pytest.raises(ValueError, match="no context prior"):
        IntentTracker(model).set_context([f], [[1.0]])


def test_model_file_carries_the_prior(trajair, tmp_path):
    model, sub = trajair
    learner = dict(model.learner)
    learner[CONTEXT_PRIOR_KEY] = NoContext(model.n_states, len(model.goal_states), ["x"]).to_dict()
    assert IntentTracker(dataclasses.replace(model, learner=learner)).prior is None  # NoContext: context-free
    c = np.arange(model.n_states, dtype=float)
    learner[CONTEXT_PRIOR_KEY] = LogLinearStub(["x"], model.n_states, len(model.goal_states), c).to_dict()
    m2 = dataclasses.replace(model, learner=learner)
    assert isinstance(IntentTracker(m2).prior, LogLinearStub)
    with pytest.raises(ValueError, match="needs report column"):
        predict_reports(m2, sub.head(20))


def test_tracker_and_dbn_tilt_the_chain_alike(trajair):
    """A goal tilt enters the tracker as the DBN's h-transform: the same P_x from one w_eff."""
    from hier_intent.dbn import DBNParameters
    from hier_intent.priors import tilt_rows

    model, _ = trajair
    G = len(model.goal_states)
    v = np.linspace(-2.0, 2.0, G)
    prior = FunctionPrior(["x"], model.n_states, G, goals=lambda X: X[:, :1] * v)
    trk = IntentTracker(model, prior=prior)
    trk.set_context(["a", "b"], [[0.8], [-1.2]])
    params = DBNParameters.from_navigation_model(model)
    w = trk._tilts.log_w(["a", "b"])
    S = model.n_states
    for i, x in enumerate((0.8, -1.2)):
        want = params.with_context(prior, [x]).nav_transition
        np.testing.assert_allclose(tilt_rows(trk.ma.P, np.arange(S), np.broadcast_to(w[i], (S, S))), want,
                                   rtol=0, atol=1e-12)


def test_model_prior_encodes_raw_reports_with_its_encoder(trajair):
    """A model that records a prior on the encoder's wind features (``wind_east_ms``) and that
    encoder predicts from raw reports (columns ``wind_east_mps``) as with the encoded context."""
    from hier_intent.context import ContextEncoder

    model, sub = trajair
    wind = dict(zip(sub["flight_id"].unique(), (4.0, -3.0)))  # the fixture's two flights flew in calm air
    sub = sub.assign(wind_east_mps=sub["flight_id"].map(wind))
    enc = ContextEncoder(["wind"]).fit(sub, "KBTP")
    frame = enc.transform(sub, per="flight").to_frame()
    frame.index = frame.index.astype(str)
    c = np.random.default_rng(7).normal(0.0, 0.5, model.n_states)
    prior = LogLinearStub(list(frame.columns), model.n_states, len(model.goal_states), c)
    learner = dict(model.learner)
    learner[CONTEXT_PRIOR_KEY] = prior.to_dict()
    learner["context_encoder"] = enc.to_dict()
    m2 = dataclasses.replace(model, learner=learner)
    got = _predict(m2, sub)
    pd.testing.assert_frame_equal(got, _predict(model, sub, prior=prior, context=frame))
    assert not got.equals(_predict(model, sub))  # the wind tilt changes the paths
