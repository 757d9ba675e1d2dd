"""k-means navigation states (learning/clustering.py)."""

import numpy as np
import pytest
from sklearn.base import clone

from hier_intent.model import TCPKind
from hier_intent.learning.clustering import (THESIS_N_CLUSTERS, NavigationStateClustering, knee_point)

SEED = 11

CENTERS = {
    TCPKind.TURN_START: np.array([[2000.0, 0, 300], [-2000, 0, 300], [0, 2500, 300], [0, -2500, 150]]),
    TCPKind.CLIMB_DESCENT_START: np.array([[1500.0, 1500, 300], [-1500, -1500, 0], [3000, -1000, 150]]),
    TCPKind.CLIMB_DESCENT_END: np.array([[-3000.0, 2000, 300], [500, -3000, 0]]),
}
SD_H, SD_V = 100.0, 20.0


def blobs(rng, per_cluster=150):
    X, kinds = [], []
    for kind, C in CENTERS.items():
        for c in C:
            X.append(c + rng.normal(size=(per_cluster, 3)) * [SD_H, SD_H, SD_V])
            kinds += [kind] * per_cluster
    return np.concatenate(X), kinds


def test_auto_k_recovers_well_separated_clusters_and_their_spread():
    rng = np.random.default_rng(SEED)
    X, kinds = blobs(rng, per_cluster=300)
    m = NavigationStateClustering(np.random.default_rng(SEED), n_clusters="auto", k_max=12).fit(X, kinds)
    assert m.n_clusters_ == {k: len(C) for k, C in CENTERS.items()}
    assert len(m.states_) == 9 and [s.index for s in m.states_] == list(range(9))
    for kind, C in CENTERS.items():
        got = m.cluster_centers_[[i for i, k in enumerate(m.state_kinds_) if k == kind]]
        d = np.linalg.norm(got[:, None] - C[None], axis=2)
        assert np.all(d.min(axis=0) < 30.0)  # each true centre found (sd/√300 ≈ 6 m)
    # Spherical horizontal variance per axis (2·300 dof, rel. s.d. 0.06); vertical (0.08).
    np.testing.assert_allclose(m.var_h_, SD_H**2, rtol=0.2)
    np.testing.assert_allclose(m.var_v_, SD_V**2, rtol=0.3)
    assert np.all(m.counts_ == 300)
    # The curve (thesis fig. 4-1) decreases in k; the knee is its chosen k.
    for kind, c in m.curve_.items():
        assert np.all(np.diff(c["mean_distance_m"]) < 1e-6 * c["mean_distance_m"][0] + 1.0)
        assert knee_point(c["k"], c["mean_distance_m"]) == m.auto_k_[kind]
        assert c["mean_distance_m"][0] > 1000.0 > c["mean_distance_m"][len(CENTERS[kind]) - 1]


def test_thesis_defaults_and_labels():
    rng = np.random.default_rng(SEED + 1)
    X, kinds = blobs(rng, per_cluster=60)
    m = NavigationStateClustering(np.random.default_rng(SEED), k_max=None).fit(X, kinds)
    assert m.n_clusters_ == THESIS_N_CLUSTERS
    assert len(m.states_) == 24 and m.curve_ == {}
    assert [s.name for s in m.states_][:2] == ["CT0", "CT1"]
    # Labels are state indices of the MCP's own kind; predict reproduces the training labels.
    assert all(m.state_kinds_[lab] == TCPKind(k) for lab, k in zip(m.labels_, kinds))
    np.testing.assert_array_equal(m.predict(X, kinds), m.labels_)
    # Nearest centroid within the kind.
    d = np.linalg.norm(X[:, None] - m.cluster_centers_[None], axis=2)
    for i in range(0, len(X), 37):
        cand = np.array([j for j, k in enumerate(m.state_kinds_) if k is TCPKind(kinds[i])])
        assert m.labels_[i] == cand[np.argmin(d[i, cand])]


def test_reproducible_from_the_generator():
    rng = np.random.default_rng(SEED + 2)
    X, kinds = blobs(rng, per_cluster=40)
    a = NavigationStateClustering(np.random.default_rng(5), k_max=6).fit(X, kinds)
    b = NavigationStateClustering(np.random.default_rng(5), k_max=6).fit(X, kinds)
    np.testing.assert_array_equal(a.cluster_centers_, b.cluster_centers_)
    np.testing.assert_array_equal(a.labels_, b.labels_)
    c = clone(a)
    assert not hasattr(c, "states_") and c.get_params()["k_max"] == 6


def test_variance_floor_and_string_kinds():
    X = np.array([[0.0, 0, 300], [0, 0, 300], [5000, 0, 300]])
    m = NavigationStateClustering(np.random.default_rng(0), n_clusters={"CV->CT": 2}, k_max=None,
                                  min_std_h_m=30.0, min_std_v_m=7.0).fit(X, ["CV->CT"] * 3)
    np.testing.assert_allclose(m.var_h_, 900.0)  # coincident members: the documented floor
    np.testing.assert_allclose(m.var_v_, 49.0)
    assert m.n_clusters_[TCPKind.CLIMB_DESCENT_START] == 0


def test_observation_init_is_block_diagonal_and_stochastic():
    rng = np.random.default_rng(SEED + 3)
    X, kinds = blobs(rng, per_cluster=50)
    m = NavigationStateClustering(np.random.default_rng(1), n_clusters="auto", k_max=8).fit(X, kinds)
    O = m.observation_init(X, kinds, n_goal_states=2)
    K = len(m.states_)
    assert O.shape == (K + 2, K + 2)
    np.testing.assert_allclose(O.sum(axis=1), 1.0)
    sk = list(m.state_kinds_)
    for j in range(K):
        for k in range(K):
            if sk[j] != sk[k]:
                assert O[j, k] == 0.0
    assert np.all(np.diag(O)[:K] > 0.95)  # well-separated clusters: labels are nearly exact
    np.testing.assert_array_equal(O[K:, K:], np.eye(2))


def test_knee_point():
    ks = np.arange(1, 11)
    assert knee_point(ks, [100, 40, 10, 8, 7, 6, 5, 4, 3, 2]) == 3
    assert knee_point(ks, np.full(10, 5.0)) == 1
    assert knee_point([4], [1.0]) == 4


def test_bad_input():
    X = np.zeros((5, 3))
    with pytest.raises(ValueError, match="goal"):
        NavigationStateClustering(np.random.default_rng(0)).fit(X, [TCPKind.GOAL] * 5)
    with pytest.raises(ValueError, match="CT→CV"):
        NavigationStateClustering(np.random.default_rng(0)).fit(X, [None] * 5)
    with pytest.raises(ValueError, match="distinct"):
        NavigationStateClustering(np.random.default_rng(0), k_max=None).fit(
            np.arange(15.0).reshape(5, 3), ["CV->CT"] * 5)  # thesis k = 11 > 5 MCPs
    with pytest.raises(ValueError, match="shape"):
        NavigationStateClustering(np.random.default_rng(0)).fit(np.zeros((5, 2)), ["CV->CT"] * 5)
    with pytest.raises(ValueError, match="Generator"):
        NavigationStateClustering(42).fit(X, ["CV->CT"] * 5)
    with pytest.raises(ValueError, match="k_max"):
        NavigationStateClustering(np.random.default_rng(0), n_clusters="auto", k_max=None).fit(
            X, ["CV->CT"] * 5)
    m = NavigationStateClustering(np.random.default_rng(0), n_clusters={TCPKind.TURN_START: 1},
                                  k_max=None).fit(np.arange(15.0).reshape(5, 3), ["CV->CT"] * 5)
    with pytest.raises(ValueError, match="no states of kind"):
        m.predict(np.zeros((1, 3)), ["CD->CH"])
