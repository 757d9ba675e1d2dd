"""Behavior HMM (hier_intent.inference.behavior_hmm): forward filter vs brute force, emissions, features, bad input."""

import itertools

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.behavior_hmm import (FEATURES, RECORD_COLUMNS, EmissionParams, FeatureMatrix,
                                                behavior_filter, behavior_filter_step, emission_log_likelihood,
                                                feature_matrix, record_features, scaled_emission, transform_features)
from hier_intent.inference.tracker import classify_reports

SEED = 909


def brute_force_filter(pi0, P, log_e):
    """P(b_t | y_1..y_t) by enumerating every path b_1..b_t (tiny T only)."""
    T, S = log_e.shape
    out = np.zeros((T, S))
    for t in range(T):
        w = np.zeros(S)
        for path in itertools.product(range(S), repeat=t + 1):
            p = pi0[path[0]] * np.exp(log_e[0, path[0]])
            for u in range(1, t + 1):
                p *= P[path[u - 1], path[u]] * np.exp(log_e[u, path[u]])
            w[path[-1]] += p
        out[t] = w / w.sum()
    return out


def test_filter_equals_brute_force_enumeration():
    rng = np.random.default_rng(SEED)
    pi0 = np.array([0.3, 0.7])
    P = np.array([[0.8, 0.2], [0.05, 0.95]])
    lengths = np.array([5, 1, 3, 6])
    le = rng.normal(-3.0, 2.0, size=(lengths.sum(), 2))
    post = behavior_filter(pi0, P, le, lengths)
    off = np.r_[0, np.cumsum(lengths)[:-1]]
    for o, n in zip(off, lengths):
        np.testing.assert_allclose(post[o:o + n], brute_force_filter(pi0, P, le[o:o + n]), rtol=1e-12, atol=1e-14)
    assert np.all((post >= 0) & (post <= 1))
    np.testing.assert_allclose(post.sum(axis=1), 1.0)


def test_filter_has_no_underflow_and_step_form_agrees():
    pi0 = np.array([0.5, 0.5])
    P = np.array([[0.9, 0.1], [0.1, 0.9]])
    le = np.array([[-2000.0, -2001.0], [-5000.0, -4998.0], [-1e5, -1e5]])  # exp() would underflow to 0
    post = behavior_filter(pi0, P, le, [3])
    np.testing.assert_allclose(post, brute_force_filter(pi0, P, le - le.max(axis=1, keepdims=True)), rtol=1e-12)
    # streaming form, one report at a time
    b = behavior_filter_step(pi0[None, :], None, le[:1])
    np.testing.assert_allclose(b[0], post[0])
    for t in (1, 2):
        b = behavior_filter_step(b, P, le[t:t + 1])
        np.testing.assert_allclose(b[0], post[t], rtol=1e-12)


def test_asymmetric_transition_convention():
    # P[i, j] = p(next = j | now = i): from 0 the chain always moves to 1, 1 is absorbing.
    pi0 = np.array([1.0, 0.0])
    P = np.array([[0.0, 1.0], [0.0, 1.0]])
    le = np.zeros((3, 2))  # uninformative emissions
    post = behavior_filter(pi0, P, le, [3])
    np.testing.assert_allclose(post, [[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    # the transpose would send the chain back to 0 and is a different answer
    post_t = behavior_filter(np.array([0.0, 1.0]), np.array([[0.3, 0.7], [0.6, 0.4]]), le, [3])
    np.testing.assert_allclose(post_t[1], [0.6, 0.4])


def test_emission_density_matches_scipy():
    rng = np.random.default_rng(SEED)
    S, K, D = 2, 3, 3
    w = rng.dirichlet(np.ones(K), size=S)
    em = EmissionParams(np.log(w), rng.normal(size=(S, K, D)), rng.uniform(0.3, 2.0, (S, K, D)),
                        rng.uniform(0.05, 0.95, (S, K, D)))
    z = rng.normal(size=(7, D))
    a = rng.random((7, D)) < 0.3
    cont = np.array([True, False, True])
    got = emission_log_likelihood(em, z, a, cont)
    want = np.zeros((7, S))
    for r in range(7):
        for i in range(S):
            tot = 0.0
            for k in range(K):
                p = w[i, k]
                for d in range(D):
                    rho = em.p_bound[i, k, d]
                    if a[r, d]:
                        p *= rho
                    else:
                        p *= (1 - rho) * (norm.pdf(z[r, d], em.mean[i, k, d], em.sd[i, k, d]) if cont[d] else 1.0)
                tot += p
            want[r, i] = np.log(tot)
    np.testing.assert_allclose(got, want, rtol=1e-10)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="log-likelihoods"):
        transform_features({"log_q1_best": [np.nan, -1.0]}, ("log_q1_best",))
    with pytest.raises(ValueError, match="log-likelihoods"):
        transform_features({"log_q1_best": [0.5]}, ("log_q1_best",))
    with pytest.raises(ValueError, match="counts"):
        transform_features({"rejections_recent": [-1]}, ("rejections_recent",))
    with pytest.raises(ValueError, match="unknown features"):
        transform_features({"x": [1.0]}, ("x",))
    with pytest.raises(ValueError, match="lack"):
        transform_features({"log_q1_best": [-1.0]}, ("log_q1_best", "alt_agl_m"))
    with pytest.raises(ValueError, match="finite"):
        transform_features({"alt_agl_m": [np.nan]}, ("alt_agl_m",))
    with pytest.raises(ValueError, match="sum to R"):
        FeatureMatrix(np.zeros((4, 1)), np.zeros((4, 1), bool), [3], ("alt_agl_m",), [True])
    with pytest.raises(ValueError, match="one shape"):
        FeatureMatrix(np.zeros((4, 1)), np.zeros((4, 2), bool), [4], ("alt_agl_m",), [True])
    with pytest.raises(ValueError, match="finite"):
        FeatureMatrix(np.full((2, 1), np.nan), np.zeros((2, 1), bool), [2], ("alt_agl_m",), [True])
    with pytest.raises(ValueError, match="NaN"):
        scaled_emission([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="impossible"):
        scaled_emission([[-np.inf, -np.inf]])
    with pytest.raises(ValueError, match="sum to R"):
        behavior_filter([0.5, 0.5], np.eye(2), np.zeros((3, 2)), [2])
    with pytest.raises(ValueError, match="probability"):
        behavior_filter([0.5, 0.6], np.eye(2), np.zeros((2, 2)), [2])


def test_transforms_and_bounds():
    rec = {"log_q1_best": [0.0, -1.0, -np.inf], "log_q1_all": [0.0, -1.0, -2.0], "has_history": [1, 0, 1],
           "t_since_misfit_s": [np.nan, 0.0, 9.0], "rejections_recent": [0, 2, 1], "log_q0_mcp": [np.nan, -3.0, 0.0],
           "dist_airport_m": [0.0, 1000.0, 2000.0], "alt_agl_m": [-10.0, 300.0, 1000.0]}
    z, a, c = transform_features(rec, FEATURES)
    np.testing.assert_allclose(z[:, 0], [0.0, -np.log(2.0), 0.0])
    assert a[:, 0].tolist() == [False, False, True]
    assert a[:, 2].tolist() == [False, True, False] and not c[2]
    assert a[:, 3].tolist() == [True, False, False]
    np.testing.assert_allclose(z[2, 3], np.log(10.0))
    assert a[:, 4].tolist() == [True, False, False]
    np.testing.assert_allclose(z[1, 4], np.log(2.0))
    assert a[:, 5].tolist() == [True, False, False]
    np.testing.assert_allclose(z[:, 6], np.log1p([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(z[:, 7], [-0.01, 0.3, 1.0])


@pytest.fixture(scope="module")
def sim():
    ds = simulate_dataset(load_airport("thesis"), 2, 2, np.random.default_rng(SEED))
    return ds.reports.groupby("flight_id", sort=False).head(300).reset_index(drop=True)


def test_record_features_share_the_threshold_classifier_inputs(sim):
    m = faa_pattern_model("thesis")
    rec = record_features(m, sim)
    cl = classify_reports(m, sim)
    assert list(rec.columns) == list(RECORD_COLUMNS)
    a = rec.sort_values(["flight_id", "t"]).reset_index(drop=True)
    b = cl.sort_values(["flight_id", "t"]).reset_index(drop=True)
    assert len(a) == len(b)
    for col in ("log_q1_best", "k_man", "has_history"):
        np.testing.assert_array_equal(a[col].to_numpy(), b[col].to_numpy())
    assert (a["log_q1_all"] >= a["log_q1_best"]).all()  # the max over every state ≥ over the reachable ones
    # t_since_misfit is defined exactly after the first rejection; k_man restarts there (1 Hz reports)
    for _f, g in a.groupby("flight_id"):
        k = g["k_man"].to_numpy()
        tm = g["t_since_misfit_s"].to_numpy()
        first_rej = np.flatnonzero(k == 0)
        first_rej = first_rej[first_rej > 0]
        if first_rej.size:
            assert np.isnan(tm[:first_rej[0]]).all() and np.isfinite(tm[first_rej[0]:]).all()
            assert tm[first_rej[0]] == 0.0
        else:
            assert np.isnan(tm).all()
    assert (a["rejections_recent"] >= 0).all()
    d = a["dist_airport_m"].to_numpy()
    assert np.isfinite(d).all() and (d >= 0).all() and np.isfinite(a["alt_agl_m"]).all()
    fm = feature_matrix(rec)
    assert fm.n_reports == len(rec) and set(fm.flight_ids) == set(sim["flight_id"])
    assert np.all(np.diff(rec["t"].to_numpy()[fm.order][:fm.lengths[0]]) > 0)


def test_feature_matrix_rejects_bad_records():
    with pytest.raises(ValueError, match="DataFrame"):
        feature_matrix(np.zeros((3, 8)))
    with pytest.raises(ValueError, match="flight_id"):
        feature_matrix(pd.DataFrame({"t": [0.0]}))
    df = pd.DataFrame({"flight_id": ["a", "a"], "t": [0.0, 1.0], "log_q1_best": [-1.0, np.nan]})
    with pytest.raises(ValueError, match="log-likelihoods"):
        feature_matrix(df, ("log_q1_best",))


def test_record_features_default_estimator_is_the_models(sim):
    """Default ``estimator_config=None``: the estimator the model records, as classify_reports /
    predict_reports (``resolve_config``) — not one re-estimated from the batch."""
    import dataclasses
    import inspect

    from hier_intent.inference.config import MatchingConfig, learner_record
    from hier_intent.inference.estimation import EstimatorConfig, HorizontalMeasurement
    from hier_intent.inference.extraction import GoalEventRules

    assert inspect.signature(record_features).parameters["estimator_config"].default is None
    faa = faa_pattern_model("thesis")
    est = EstimatorConfig.thesis(h_meas=HorizontalMeasurement.position_only())  # not the data's ("auto": thesis)
    m = dataclasses.replace(faa, learner={**faa.learner, **learner_record(
        est, "thesis", 10.0, False, GoalEventRules(), MatchingConfig())})
    a = record_features(m, sim).sort_values(["flight_id", "t"]).reset_index(drop=True)
    b = classify_reports(m, sim).sort_values(["flight_id", "t"]).reset_index(drop=True)
    auto = record_features(m, sim, estimator_config="auto").sort_values(["flight_id", "t"]).reset_index(drop=True)
    for col in ("log_q1_best", "k_man", "has_history"):
        np.testing.assert_array_equal(a[col].to_numpy(), b[col].to_numpy())
    assert len(auto) != len(a) or not np.array_equal(auto["log_q1_best"].to_numpy(), a["log_q1_best"].to_numpy())
