"""Pyro behavior classifier (hier_intent.learning.pyro_behavior): recovery, files, bad input, ROC comparison."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.behavior_hmm import FeatureMatrix, behavior_filter
from hier_intent.learning.experiments.evaluation import tpr_at_fpr
from hier_intent.learning.experiments.behavior_comparison import (behavior_classifier_comparison, roc_points,
                                                                  trajair_behavior_comparison)
from hier_intent.learning.pyro_behavior import BEHAVIOR_CLASSIFIER_VERSION, PyroBehaviorClassifier

SEED = 5150
FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
NAMES = ("log_q1_best", "alt_agl_m")


def sticky_chain_data(rng, n_seq=60):
    """Sequences from a known sticky chain with Gaussian emissions (2 features)."""
    P = np.array([[0.97, 0.03], [0.01, 0.99]])
    pi0 = np.array([0.4, 0.6])
    mu = np.array([[-1.0, 0.5], [1.0, -0.5]])
    sd = np.array([[0.7, 1.0], [0.5, 0.8]])
    L = rng.integers(100, 300, size=n_seq)
    zs, bs = [], []
    for n in L:
        b = np.empty(n, int)
        b[0] = rng.choice(2, p=pi0)
        u = rng.random(n)
        for t in range(1, n):
            b[t] = b[t - 1] if u[t] < P[b[t - 1], b[t - 1]] else 1 - b[t - 1]
        zs.append(mu[b] + sd[b] * rng.standard_normal((n, 2)))
        bs.append(b)
    fm = FeatureMatrix(np.concatenate(zs), np.zeros((L.sum(), 2), bool), L, NAMES, np.array([True, True]))
    return fm, np.concatenate(bs), dict(P=P, pi0=pi0, mu=mu, sd=sd)


@pytest.fixture(scope="module")
def synthetic():
    rng = np.random.default_rng(SEED)
    fm, b, truth = sticky_chain_data(rng)
    clf = PyroBehaviorClassifier(seed=1, features=NAMES, n_components=1, n_steps=100, init="median").fit(fm)
    return fm, b, truth, clf


def test_fit_recovers_a_known_sticky_chain(synthetic):
    fm, b, truth, clf = synthetic
    # ≈ 12,000 reports, ≈ 150 switches: the switch probabilities to ±40 % relative, the emissions to 0.05
    np.testing.assert_allclose(np.diag(clf.transmat_), np.diag(truth["P"]), atol=0.012)
    np.testing.assert_allclose(clf.transmat_[0, 1] / truth["P"][0, 1], 1.0, atol=0.4)
    np.testing.assert_allclose(clf.transmat_[1, 0] / truth["P"][1, 0], 1.0, atol=0.4)
    np.testing.assert_allclose(clf.transmat_.sum(axis=1), 1.0)
    mu = clf.emission_.mean[:, 0, :] * clf.feature_scale_ + clf.feature_loc_
    sd = clf.emission_.sd[:, 0, :] * clf.feature_scale_
    np.testing.assert_allclose(mu, truth["mu"], atol=0.05)
    np.testing.assert_allclose(sd, truth["sd"], atol=0.05)
    assert not clf.swapped_  # class 1 already had the higher log_q1_best mean (+1 vs −1)
    p = clf.predict_proba(fm)
    assert p.shape == (fm.n_reports,) and np.all((p >= 0) & (p <= 1))
    assert ((p > 0.5) == b).mean() > 0.97
    # the filter is the fitted chain's forward algorithm
    le, _ = clf.log_emission(fm)
    np.testing.assert_allclose(p, behavior_filter(clf.startprob_, clf.transmat_, le, fm.lengths)[:, 1])
    # better than a far-off chain
    assert clf.log_likelihood_ > -2.0 * fm.n_reports * 1.6
    assert np.isfinite(clf.loss_history_).all()


def test_label_switching_is_fixed_deterministically():
    rng = np.random.default_rng(SEED + 1)
    fm, b, truth = sticky_chain_data(rng, n_seq=20)
    flipped = FeatureMatrix(fm.z * np.array([-1.0, 1.0]), fm.bound, fm.lengths, NAMES, fm.continuous)
    clf = PyroBehaviorClassifier(seed=3, features=NAMES, n_components=1, n_steps=60, init="median").fit(flipped)
    p = clf.predict_proba(flipped)
    # class b = 0 now has the higher Q1 feature, so it is "complying"
    assert ((p > 0.5) == (b == 0)).mean() > 0.95
    mu = clf.emission_.mean[:, 0, 0]
    assert mu[1] > mu[0]


def test_threshold_init_names_the_classes_where_the_q1_rule_fails():
    """The no-history class can have the higher Q1 (eq. 5.24 maximises over every state): naming by
    agreement with alg. 3's initial split gets it right, the "higher Q1" rule does not."""
    rng = np.random.default_rng(SEED + 3)
    L = rng.integers(150, 250, size=24)
    b = np.repeat(np.arange(24) % 2, L)  # whole flights: 1 complying, 0 not
    R = b.size
    h = np.where(b == 1, rng.random(R) < 0.95, rng.random(R) < 0.1)  # complying: a valid history
    zq = np.where(b == 1, -0.6, -0.15) + 0.1 * rng.standard_normal(R)  # −log(1 − ℓ_r): higher without history
    z = np.column_stack([zq, np.zeros(R)])
    a = np.column_stack([np.zeros(R, bool), ~h])
    fm = FeatureMatrix(z, a, L, ("log_q1_best", "has_history"), np.array([True, False]))
    thr = PyroBehaviorClassifier(seed=5, features=fm.names, n_components=1, n_steps=40).fit(fm)
    assert ((thr.predict_proba(fm) > 0.5) == b).mean() > 0.95
    med = PyroBehaviorClassifier(seed=5, features=fm.names, n_components=1, n_steps=40, init="median").fit(fm)
    assert ((med.predict_proba(fm) > 0.5) == b).mean() < 0.05  # the Q1 rule names the wrong class


def test_semi_supervised_clamps_labels():
    rng = np.random.default_rng(SEED + 2)
    fm, b, truth = sticky_chain_data(rng, n_seq=20)
    y = np.where(np.arange(fm.n_reports) % 2 == 0, b, -1)  # half the reports labelled
    clf = PyroBehaviorClassifier(seed=4, features=NAMES, n_components=1, n_steps=60).fit(fm, y)
    assert clf.labelled_share_ == pytest.approx(0.5, abs=0.01)
    assert not clf.swapped_
    assert ((clf.predict_proba(fm) > 0.5) == b).mean() > 0.97
    # per-flight labels for half the flights (a Series by flight id; the others unlabelled)
    ids = tuple(f"f{i}" for i in range(fm.lengths.size))
    fm_ids = FeatureMatrix(fm.z, fm.bound, fm.lengths, NAMES, fm.continuous, flight_ids=ids)
    seq = fm.sequence_index()
    const = np.array([np.all(b[seq == i] == b[o]) for i, o in enumerate(fm.offsets)])  # no switch in the flight
    pick = np.flatnonzero(const)[::2]
    ser = pd.Series(b[fm.offsets[pick]].astype(bool), index=[ids[i] for i in pick])
    semi = PyroBehaviorClassifier(seed=4, features=NAMES, n_components=1, n_steps=60).fit(fm_ids, ser)
    assert pick.size > 0 and semi.labelled_share_ == pytest.approx(fm.lengths[pick].sum() / fm.n_reports)
    assert ((semi.predict_proba(fm_ids) > 0.5) == b).mean() > 0.95
    with pytest.raises(ValueError, match="1 \\(complying\\)"):
        PyroBehaviorClassifier(seed=4, features=NAMES, n_steps=2).fit(fm, np.full(fm.n_reports, 2))


def test_save_load_round_trip_and_wrong_version(synthetic, tmp_path):
    fm, _b, _t, clf = synthetic
    path = clf.save(tmp_path / "bcls.json")
    back = PyroBehaviorClassifier.load(path)
    np.testing.assert_array_equal(back.predict_proba(fm), clf.predict_proba(fm))
    assert back.get_params() == clf.get_params()
    np.testing.assert_array_equal(back.transmat_, clf.transmat_)
    d = json.loads(path.read_text())
    d["version"] = BEHAVIOR_CLASSIFIER_VERSION + 1
    (tmp_path / "v2.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="version 2 is not supported"):
        PyroBehaviorClassifier.load(tmp_path / "v2.json")
    d["format"] = "something-else"
    (tmp_path / "other.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="not a hier-intent-behavior-classifier"):
        PyroBehaviorClassifier.load(tmp_path / "other.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        PyroBehaviorClassifier.load(tmp_path / "bad.json")


def test_saved_file_is_strict_json_and_non_finite_values_load_back(synthetic, tmp_path):
    """A non-finite loss or log-likelihood is written as null (strict JSON, hier_intent.jsonio) and read back as NaN."""
    import copy

    fm, _b, _t, clf = synthetic
    odd = copy.deepcopy(clf)
    odd.loss_history_ = odd.loss_history_.copy()
    odd.loss_history_[0] = np.inf
    odd.log_likelihood_ = float("nan")
    path = odd.save(tmp_path / "odd.json")

    def no_constant(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    d = json.loads(path.read_text(), parse_constant=no_constant)
    assert d["fitted"]["loss_history"][0] is None and d["fitted"]["log_likelihood"] is None
    back = PyroBehaviorClassifier.load(path)
    assert np.isnan(back.loss_history_[0]) and np.isnan(back.log_likelihood_)
    np.testing.assert_array_equal(back.loss_history_[1:], clf.loss_history_[1:])
    np.testing.assert_array_equal(back.predict_proba(fm), clf.predict_proba(fm))


def test_bad_input(synthetic):
    fm, _b, _t, clf = synthetic
    with pytest.raises(ValueError, match="not fitted"):
        PyroBehaviorClassifier(seed=0).predict_proba(fm)
    with pytest.raises(ValueError, match="no default"):
        PyroBehaviorClassifier(seed=None, features=NAMES).fit(fm)
    with pytest.raises(ValueError, match="init must be"):
        PyroBehaviorClassifier(seed=0, features=NAMES, init="kmeans").fit(fm)
    with pytest.raises(ValueError, match="n_components"):
        PyroBehaviorClassifier(seed=0, features=NAMES, n_components=0).fit(fm)
    with pytest.raises(ValueError, match="features"):
        clf.predict_proba(FeatureMatrix(fm.z[:, :1], fm.bound[:, :1], fm.lengths, ("log_q1_best",), [True]))
    with pytest.raises(ValueError, match="DataFrame"):
        clf.predict_proba(np.zeros((5, 2)))
    bad = pd.DataFrame({"flight_id": ["a"] * 3, "t": [0.0, 1.0, 2.0], "log_q1_best": [-1.0, np.nan, -2.0],
                        "alt_agl_m": [300.0, 300.0, 300.0]})
    with pytest.raises(ValueError, match="log-likelihoods"):
        clf.predict_proba(bad)
    with pytest.raises(ValueError, match="one entry per report"):
        PyroBehaviorClassifier(seed=0, features=NAMES, n_steps=2).fit(fm, np.zeros(3))
    with pytest.raises(ValueError, match="log_q1"):
        PyroBehaviorClassifier(seed=0, features=("alt_agl_m",), n_steps=2).fit(
            FeatureMatrix(fm.z[:, 1:], fm.bound[:, 1:], fm.lengths, ("alt_agl_m",), [True]))


def test_roc_points_and_tpr_at_fpr():
    s = np.array([0.9, 0.8, 0.8, 0.3, 0.2, 0.1])
    pos = np.array([1, 1, 0, 1, 0, 0], bool)
    roc = roc_points(s, pos)
    assert [(r["fpr"], r["tpr"]) for r in roc] == [(0, 0), (0, 1 / 3), (1 / 3, 2 / 3), (1 / 3, 1), (2 / 3, 1), (1, 1)]
    assert tpr_at_fpr(roc, 0.0) == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="both classes"):
        roc_points(s, np.ones(6, bool))


@pytest.fixture(scope="module")
def small_sim():
    ap = load_airport("thesis")
    head = lambda ds: ds.reports.groupby("flight_id", sort=False).head(300).reset_index(drop=True)  # noqa: E731
    tr = simulate_dataset(ap, 2, 2, np.random.default_rng(SEED))
    te = simulate_dataset(ap, 2, 2, np.random.default_rng(SEED + 1))
    return head(tr), tr.truth, head(te), te.truth


def test_comparison_end_to_end_on_a_tiny_simulated_set(small_sim):
    tr, trt, te, tet = small_sim
    model = faa_pattern_model("thesis")
    out = behavior_classifier_comparison(model, tr, trt, te, tet, rng=np.random.default_rng(SEED),
                                         classifier_kwargs={"n_steps": 15}, return_records=True)
    for k in ("pyro", "threshold", "roc"):
        assert k in out
    assert 0.0 <= out["pyro"]["tpr_at_fpr_0.05"] <= 1.0 and 0.0 <= out["threshold"]["tpr_at_fpr_0.05"] <= 1.0
    assert set(out["roc"]) == {"pyro", "threshold"}
    assert out["n_reports"] == len(out["records"]["test"]) == out["n_positive"] + out["n_negative"]
    assert out["n_flights"] == 4 and out["n_positive"] > 0 and out["n_negative"] > 0
    p = out["p_complying"]
    assert np.all((p >= 0) & (p <= 1))
    # the Pyro TPR is recomputed from its probabilities with the evaluation's tpr_at_fpr
    lab = out["records"]["test"]["flight_id"].str.startswith("ops")
    assert tpr_at_fpr(roc_points(p, lab.to_numpy()), 0.05) == pytest.approx(out["pyro"]["tpr_at_fpr_0.05"])
    # the threshold ROC is the evaluation's sweep (121 p_cl_min × 3 τ_cl)
    assert len(out["roc"]["threshold"]) == 121 * 3
    # labelled fit (every training flight clamped)
    lab_out = behavior_classifier_comparison(model, tr, trt, te, tet, rng=np.random.default_rng(SEED),
                                             labelled=True, classifier_kwargs={"n_steps": 15})
    assert lab_out["pyro"]["labelled"] == 1.0 and lab_out["pyro"]["labelled_report_share"] == 1.0
    assert 0.0 <= lab_out["pyro"]["tpr_at_fpr_0.05"] <= 1.0
    with pytest.raises(ValueError, match="share"):
        behavior_classifier_comparison(model, tr, trt, te, tet, rng=np.random.default_rng(0), labelled=1.5)
    with pytest.raises(ValueError, match="Generator"):
        behavior_classifier_comparison(model, tr, trt, te, tet, rng=1)
    with pytest.raises(ValueError, match="train_truth"):
        behavior_classifier_comparison(model, tr, None, te, tet, rng=np.random.default_rng(0), labelled=True)


def _synthetic_transit(like: pd.DataFrame, rng) -> pd.DataFrame:
    """A non-complying flight in the fixture's format: straight and level 1,500 m above the field at
    60 m/s for 300 s, crossing the 5-km circle from the south-west (position noise 5 m, 3 m)."""
    t = np.arange(300.0)
    out = pd.DataFrame({c: like.iloc[0][c] for c in like.columns}, index=range(t.size))
    out["flight_id"], out["t"] = "transit", like["t"].min() + t
    out["east_m"] = -9000.0 + 60.0 * np.cos(np.radians(30.0)) * t + rng.normal(0.0, 5.0, t.size)
    out["north_m"] = -9000.0 + 60.0 * np.sin(np.radians(30.0)) * t + rng.normal(0.0, 5.0, t.size)
    out["alt_m"] = 1500.0 + rng.normal(0.0, 3.0, t.size)
    return out


@pytest.mark.skipif(not FIXTURE.is_dir(), reason="TrajAir fixture absent")
def test_trajair_fixture_features_and_fit():
    """Real ADS-B (the committed fixture: two pattern flights and a departure, all complying) plus one
    synthetic transit: the features are finite wherever they are defined, the MAP fit lowers its
    objective, and the unlabelled classifier's P(complying) separates the airport traffic from the
    transit (alg. 3's split names the classes)."""
    from hier_intent.inference.behavior_hmm import FEATURES, feature_matrix
    from hier_intent.learning.experiments.behavior_comparison import record_behavior_features, roc_auc
    from hier_intent.learning.experiments.trajair_labels import read_split, track_labels

    ap = load_airport("KBTP")
    tr = read_split(FIXTURE, "train")
    lab = track_labels(tr, ap)
    assert lab["operation"].value_counts().to_dict() == {"pattern": 2, "departure": 1, "ground": 1}
    tr = tr[tr["flight_id"].isin(lab.index[lab["operation"] != "ground"])]
    both = pd.concat([tr, _synthetic_transit(tr, np.random.default_rng(SEED))], ignore_index=True)
    rec = record_behavior_features(faa_pattern_model("KBTP"), both)
    assert len(rec) == rec.attrs["n_reports"] == len(both)  # one record per report
    fm = feature_matrix(rec, FEATURES)
    assert np.isfinite(fm.z[~fm.bound]).all()
    for name in ("dist_airport_m", "alt_agl_m"):  # where the aircraft is: always defined
        assert not fm.bound[:, FEATURES.index(name)].any()
    transit = rec["flight_id"].astype(str).to_numpy() == "transit"
    assert rec.loc[transit, "alt_agl_m"].between(1480.0, 1520.0).all()
    assert rec.loc[transit, "dist_airport_m"].min() > 0.0
    # the FAA pattern explains the pattern traffic far better than the transit (median log Q1)
    assert rec.loc[transit, "log_q1_best"].median() < rec.loc[~transit, "log_q1_best"].median() - 10.0

    clf = PyroBehaviorClassifier(seed=2, n_components=1, n_steps=20).fit(rec)
    assert np.isfinite(clf.log_likelihood_) and np.isfinite(clf.loss_history_).all()
    assert clf.loss_history_[-1] < clf.loss_history_[0]  # −log joint: the MAP fit went downhill
    p = clf.predict_proba(rec)
    assert p.shape == (len(rec),) and np.all((p >= 0) & (p <= 1))
    # measured: 0.80 on the airport traffic, < 1e-30 on the transit, AUC 1.0
    assert p[~transit].mean() > 0.5 > p[transit].mean()
    assert roc_auc(roc_points(p, ~transit)) >= 0.95


TRAJAIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "trajair" / "7days1"


@pytest.mark.slow
@pytest.mark.trajair
@pytest.mark.skipif(not (TRAJAIR / "test").is_dir(), reason="TrajAir 7days1 absent (../shared/data/trajair)")
def test_trajair_7days1_comparison():
    """TrajAir 7days1 (``../shared/data/trajair`` beside the repository): the labelled Pyro classifier
    against the threshold classifier on the same reports, both with the FAA-pattern model."""
    out = trajair_behavior_comparison(TRAJAIR, rng=np.random.default_rng(SEED), model=faa_pattern_model("KBTP"),
                                      labelled=True, classifier_kwargs={"n_steps": 30})
    assert out["labels"]["positive"] == ["pattern", "arrival", "departure"]
    # the derived labels of the split (docs/behavior_classifier.md): 242 airborne test flights scored,
    # 47 ground-only ones left out; 84,376 reports of airport operations, 14,153 of transits
    assert out["labels"]["test"]["ground"] == 47
    assert out["n_flights"] == 242 == sum(v for k, v in out["labels"]["test"].items() if k != "ground")
    assert (out["n_positive"], out["n_negative"]) == (84_376, 14_153)
    py, th = out["pyro"], out["threshold"]
    # measured (seed 5150, 30 L-BFGS steps): Pyro TPR at FPR ≤ 0.05 0.339, AUC 0.790; threshold
    # (τ_cl = 0) 0.118, AUC 0.699. The labelled sticky chain, fed distance and altitude, must beat
    # the per-report threshold by at least 0.1 in TPR (half the measured gap, for optimiser and
    # platform variation) and in AUC, and stay above a floor of 0.25.
    assert py["tpr_at_fpr_0.05"] >= th["tpr_at_fpr_0.05"] + 0.1
    assert py["tpr_at_fpr_0.05"] >= 0.25
    assert py["auc"] > th["auc_by_tau"]["0"]
