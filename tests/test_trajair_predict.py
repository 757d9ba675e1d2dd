"""Best-of-K path sets for the TrajAirNet protocol (learning/experiments/trajair_predict.py) and the
runway-in-use prior from the wind history (learning/experiments/trajair.py, issue 7)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.units import DEG, KT
from hier_intent.learning.experiments.trajair_labels import (TAILWIND_LIMIT_MPS, read_split, runway_from_wind,
                                                             runway_in_use, runway_state_from_wind, track_labels)
from hier_intent.learning.experiments.trajair_protocol import PROTOCOL_LOOKAHEAD_S, protocol_windows
from hier_intent.learning.experiments.trajair_report import targets
from hier_intent.learning.experiments.trajair_predict import (MANEUVERS, SOURCES, CandidatePool, best_of_paths, best_of_selected,
                                      candidate_distances, choose_resolution, fit_regime_weights, fit_source_weights,
                                      flight_regime, maneuver_paths, observed_kinematics, pool_from_predictions,
                                      select_coverage, select_most_probable)

SEED = 11
LA = np.asarray(PROTOCOL_LOOKAHEAD_S)
FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
NAMES = [m[0] for m in MANEUVERS]


def _turning_obs(rate, speed=50.0, heading=0.3, n=11):
    """(1, n, 3) positions at 1 s of a constant turn (ψ from north, > 0 right)."""
    t = np.arange(n, dtype=float)
    psi = heading + rate * t
    if abs(rate) < 1e-12:
        e, nn = speed * t * np.sin(heading), speed * t * np.cos(heading)
    else:
        e = speed / rate * (np.cos(heading) - np.cos(psi))
        nn = speed / rate * (np.sin(psi) - np.sin(heading))
    return np.stack([np.column_stack([e, nn, 300.0 + 2.0 * t])]), psi[-1]


def test_observed_kinematics_and_maneuvers_straight():
    obs, _ = _turning_obs(0.0)
    kin = observed_kinematics(obs)
    np.testing.assert_allclose(kin["speed"], 50.0)
    np.testing.assert_allclose(kin["heading"], 0.3)
    np.testing.assert_allclose(kin["turn_rate"], 0.0, atol=1e-12)
    np.testing.assert_allclose(kin["vz"], 2.0)
    P, names = maneuver_paths(obs, LA)
    assert names == tuple(NAMES) and P.shape == (1, len(MANEUVERS), LA.size, 3)
    cv = P[0, NAMES.index("cv")]
    np.testing.assert_allclose(cv[-1, :2], obs[0, -1, :2] + 50.0 * 120.0 * np.array([np.sin(0.3), np.cos(0.3)]))
    np.testing.assert_allclose(cv[:, 2], 320.0 + 2.0 * LA)
    np.testing.assert_allclose(P[0, NAMES.index("observed_turn")], cv, atol=1e-6)  # no turn observed


def test_maneuvers_turns():
    rate = 2.0 * DEG  # right
    obs, psi_end = _turning_obs(rate)
    kin = observed_kinematics(obs)
    np.testing.assert_allclose(kin["turn_rate"], rate, rtol=1e-9)
    P, _ = maneuver_paths(obs, LA)
    # the observed-turn hypothesis continues the circle: same radius about the same centre
    R = 50.0 / rate
    c = obs[0, -1, :2] + R * np.array([np.cos(psi_end), -np.sin(psi_end)])  # centre to the right of the track
    ot = P[0, NAMES.index("observed_turn"), :, :2]
    np.testing.assert_allclose(np.hypot(*(ot - c).T), R, rtol=1e-3)
    # 90° left at 3°/s: after 30 s the path heads ψ − 90°, straight, same speed
    lft = P[0, NAMES.index("left_90"), :, :2]
    d = lft[-1] - lft[-2]
    np.testing.assert_allclose(np.arctan2(d[0], d[1]), np.angle(np.exp(1j * (kin["heading"][0] - np.pi / 2))),
                               atol=1e-9)
    np.testing.assert_allclose(np.hypot(*d), 50.0 * 10.0, rtol=1e-3)
    rgt = P[0, NAMES.index("right_90"), :, :2]
    # left and right are mirror images about the current track line
    h = np.array([np.sin(kin["heading"][0]), np.cos(kin["heading"][0])])
    along = lambda x: (x - obs[0, -1, :2]) @ h  # noqa: E731
    np.testing.assert_allclose(along(lft), along(rgt), atol=1e-6)
    with pytest.raises(ValueError, match="obs must be"):
        observed_kinematics(np.zeros((3, 2, 3)))


def _rows(window, probs, source, base, step):
    rows = []
    for j, p in enumerate(probs):
        for q, t in enumerate(LA):
            rows.append({"window": window, "path": j, "lookahead_s": t, "east_m": base + step * j + t,
                         "north_m": 0.0, "alt_m": 300.0, "path_probability": p, "source": source})
    return rows


def test_pool_from_predictions_and_weights():
    obs = np.stack([_turning_obs(0.0)[0][0], _turning_obs(1.0 * DEG)[0][0]])
    learned = pd.DataFrame(_rows(0, [0.5, 0.3], "intent", 0.0, 100.0) + _rows(1, [1.0], "mode_only", 0.0, 0.0))
    faa = pd.DataFrame(_rows(0, [0.6, 0.2], "intent", 5000.0, 100.0) + _rows(1, [1.0], "mode_only", 0.0, 0.0))
    pool = pool_from_predictions(obs, LA, learned, faa)
    sid = {s: i for i, s in enumerate(SOURCES)}
    N, C = pool.source.shape
    assert N == 2 and pool.paths.shape == (N, C, LA.size, 3)
    for n in range(N):
        for s in np.unique(pool.source[n][pool.source[n] >= 0]):
            assert pool.weight[n][pool.source[n] == s].sum() == pytest.approx(1.0)
    assert np.sum(pool.source[0] == sid["intent"]) == 2 and np.sum(pool.source[0] == sid["faa"]) == 2
    assert np.sum(pool.source[1] == sid["mode_only"]) == 1 and np.sum(pool.source[1] == sid["faa"]) == 0
    np.testing.assert_allclose(pool.weight[0][pool.source[0] == sid["intent"]], [0.625, 0.375])
    assert np.all(pool.paths[~pool.valid] == 0.0) and np.all(pool.weight[~pool.valid] == 0.0)
    pi = np.ones(len(SOURCES))
    w = pool.mixture_weights(pi)
    np.testing.assert_allclose(w.sum(1), 1.0)
    # window 0 has intent + faa + the manoeuvres: each source an equal share
    assert w[0][pool.source[0] == sid["intent"]].sum() == pytest.approx(1 / (2 + len(MANEUVERS)))
    # window 1 lacks intent and faa: the present sources share all the mass
    assert w[1][pool.source[1] == sid["mode_only"]].sum() == pytest.approx(1 / (1 + len(MANEUVERS)))
    with pytest.raises(ValueError, match="no candidate"):
        pool.mixture_weights(np.zeros(len(SOURCES)))


def _synthetic_pool(rng, N, share_a):
    """Two far-apart non-manoeuvre sources; the future follows source 0 (``intent``) with
    probability ``share_a``, else source 1 (``faa``), plus noise growing with look-ahead."""
    Q = LA.size
    C = 2
    base = rng.normal(0, 5000.0, (N, C, Q, 3))
    pick = (rng.random(N) >= share_a).astype(int)
    sd = 20.0 + 2.0 * LA
    fut = base[np.arange(N), pick] + rng.normal(0, 1, (N, Q, 3)) * sd[None, :, None]
    pool = CandidatePool(base, np.tile(np.array([0, 1]), (N, 1)), np.ones((N, C)))
    return pool, fut, sd


def test_fit_source_weights_recovers_mixture():
    rng = np.random.default_rng(SEED)
    pool, fut, sd = _synthetic_pool(rng, 2000, 0.8)
    sw = fit_source_weights(pool, fut)
    assert sw.pi[0] == pytest.approx(0.8, abs=0.03) and sw.pi[1] == pytest.approx(0.2, abs=0.03)
    assert np.all(sw.pi[2:] == 0.0)  # absent sources
    np.testing.assert_allclose(sw.sigma_m, sd, rtol=0.1)
    assert all(b >= a - 1e-6 * abs(a) for a, b in zip(sw.log_likelihood, sw.log_likelihood[1:]))
    d = sw.to_dict()
    assert set(d["pi"]) == set(SOURCES) and d["n_windows"] == 2000
    with pytest.raises(ValueError, match="fut must be"):
        fit_source_weights(pool, fut[:, :3])


def test_select_coverage_prefers_distinct_paths():
    Q = LA.size
    # window: three near-copies going east (probability 0.3 each) and one path going north (0.1)
    east = np.stack([np.column_stack([LA * 50.0 + dy, np.full(Q, dy), np.full(Q, 300.0)]) for dy in (0.0, 5.0, 10.0)])
    north = np.column_stack([np.zeros(Q), LA * 50.0, np.full(Q, 300.0)])[None]
    paths = np.concatenate([east, north])[None]
    pool = CandidatePool(paths, np.zeros((1, 4), np.int64), np.array([[0.3, 0.3, 0.3, 0.1]]))
    w = pool.mixture_weights(np.ones(len(SOURCES)))
    sel1 = select_coverage(pool, w, 1)
    assert sel1[0, 0] == 1  # the medoid of the east cluster
    sel2 = select_coverage(pool, w, 2)
    assert set(sel2[0]) == {1, 3}  # one per manoeuvre, not two near-copies
    sel6 = select_coverage(pool, w, 6)
    assert sorted(sel6[0, :4]) == [0, 1, 2, 3] and np.all(sel6[0, 4:] == -1)
    # best-of over the selection equals a brute-force minimum
    fut = north[0][None] + 30.0
    ade, fde = best_of_selected(pool, sel2, fut)
    e = np.linalg.norm(paths[0, [1, 3]] - fut, axis=-1)
    assert ade[0] == pytest.approx(e.mean(1).min()) and fde[0] == pytest.approx(e[:, -1].min())
    with pytest.raises(ValueError, match="k must be"):
        select_coverage(pool, w, 0)


def test_coverage_beats_most_probable_on_a_bimodal_future():
    """When the future is one of two manoeuvres, 2 paths chosen for coverage score better than
    the 2 most probable (near-copies of the likelier manoeuvre)."""
    rng = np.random.default_rng(SEED)
    N, Q = 400, LA.size
    ea = np.column_stack([LA * 50.0, np.zeros(Q), np.full(Q, 300.0)])
    no = np.column_stack([np.zeros(Q), LA * 50.0, np.full(Q, 300.0)])
    paths = np.stack([ea, ea + 3.0, no])[None].repeat(N, 0)
    pool = CandidatePool(paths, np.zeros((N, 3), np.int64), np.tile([0.4, 0.35, 0.25], (N, 1)))
    fut = np.where((rng.random(N) < 0.6)[:, None, None], ea, no) + rng.normal(0, 50.0, (N, Q, 3))
    w = pool.mixture_weights(np.ones(len(SOURCES)))
    a_cov, _ = best_of_selected(pool, select_coverage(pool, w, 2), fut)
    a_top, _ = best_of_selected(pool, np.tile([0, 1], (N, 1)), fut)
    assert a_cov.mean() < 0.5 * a_top.mean()


def _line(heading_deg, offset=0.0, speed=50.0):
    """(Q, 3) straight path from the origin along ``heading_deg`` (from north), shifted sideways by ``offset`` m."""
    h = heading_deg * DEG
    return np.column_stack([LA * speed * np.sin(h) + offset * np.cos(h), LA * speed * np.cos(h) - offset * np.sin(h),
                            np.full(LA.size, 300.0)])


def _hand_pool():
    """One window: three near-copies going east (0.25, 0.2, 0.15; 5 and 10 m apart), one path north
    (0.3), one south (0.1)."""
    paths = np.stack([_line(90, 0.0), _line(90, 5.0), _line(90, 10.0), _line(0), _line(180)])[None]
    w = np.array([[0.25, 0.2, 0.15, 0.3, 0.1]])
    return CandidatePool(paths, np.zeros((1, 5), np.int64), w), w


def test_most_probable_without_merging_is_the_top_k_by_weight():
    pool, w = _hand_pool()
    dp = select_most_probable(pool, w, 3, resolution_m=0.0)
    assert list(dp.index[0]) == [3, 0, 1]  # north 0.3, then the two heaviest east copies
    np.testing.assert_allclose(dp.probability[0], [0.3, 0.25, 0.2])
    assert list(dp.n_merged[0]) == [1, 1, 1]
    np.testing.assert_allclose(dp.paths[0], pool.paths[0, [3, 0, 1]])
    # more paths than candidates: padded with −1 and probability 0
    dp7 = select_most_probable(pool, w, 7, 0.0)
    assert list(dp7.index[0, 5:]) == [-1, -1] and np.all(dp7.probability[0, 5:] == 0.0)
    assert sorted(dp7.index[0, :5]) == [0, 1, 2, 3, 4]


def test_most_probable_distinct_merges_near_duplicates():
    pool, w = _hand_pool()
    D = candidate_distances(pool.paths)
    assert D[0, 0, 1] == pytest.approx(5.0) and D[0, 0, 2] == pytest.approx(10.0) and D[0, 0, 3] > 1000.0
    dp = select_most_probable(pool, w, 3, resolution_m=20.0)
    # the east manoeuvre (0.25 + 0.2 + 0.15 = 0.6) outranks the single heavier north path (0.3)
    assert list(dp.index[0]) == [0, 3, 4]
    np.testing.assert_allclose(dp.probability[0], [0.6, 0.3, 0.1])
    assert list(dp.n_merged[0]) == [3, 1, 1]
    np.testing.assert_allclose(dp.paths[0, 0], pool.paths[0, 0])  # the most probable member stands for it
    mean = select_most_probable(pool, w, 1, 20.0, representative="mean")
    np.testing.assert_allclose(mean.paths[0, 0], (0.25 * pool.paths[0, 0] + 0.2 * pool.paths[0, 1]
                                                 + 0.15 * pool.paths[0, 2]) / 0.6)
    # d between 5 and 10 m: only the middle copy (0.2) has both others within d — its neighbourhood
    # (0.6) is the largest, so it leads and absorbs both; the first copy alone would hold 0.45
    dp7 = select_most_probable(pool, w, 5, 7.0)
    assert list(dp7.index[0]) == [1, 3, 4, -1, -1]
    np.testing.assert_allclose(dp7.probability[0], [0.6, 0.3, 0.1, 0.0, 0.0])
    assert list(dp7.n_merged[0]) == [3, 1, 1, 0, 0]
    # best-of-3 on a future going south: the literal top 3 (d = 0) misses it, the distinct set has it
    fut = pool.paths[:, 4] + 30.0
    top3 = select_most_probable(pool, w, 3, 0.0)
    a0, _ = best_of_paths(top3.paths, top3.index >= 0, fut)
    a1, f1 = best_of_paths(dp.paths, dp.index >= 0, fut)
    assert a1[0] == pytest.approx(np.linalg.norm([30.0, 30.0, 30.0])) and a0[0] > 4000.0
    assert f1[0] == pytest.approx(a1[0])


def test_most_probable_uses_the_given_weights_and_rejects_bad_input():
    pool, w = _hand_pool()
    w2 = np.array([[0.05, 0.05, 0.05, 0.35, 0.5]])  # south now dominant
    assert list(select_most_probable(pool, w2, 2, 20.0).index[0]) == [4, 3]
    # padding (source −1) never selected even with weight
    pool_pad = CandidatePool(pool.paths, np.array([[0, 0, 0, 0, -1]]), pool.weight)
    assert 4 not in select_most_probable(pool_pad, w2, 5, 0.0).index[0]
    with pytest.raises(ValueError, match="k must be"):
        select_most_probable(pool, w, 0)
    with pytest.raises(ValueError, match="resolution_m"):
        select_most_probable(pool, w, 2, -1.0)
    with pytest.raises(ValueError, match="representative"):
        select_most_probable(pool, w, 2, 1.0, representative="median")
    with pytest.raises(ValueError, match="w must be"):
        select_most_probable(pool, w[:, :3], 2)


def test_choose_resolution_merges_when_duplicates_crowd_out_a_manoeuvre():
    """Futures: east 70% (5 near-copies in the pool, 4 m apart), north 20%, south 10%. With K = 3 the
    3 candidates of largest weight (d = 0) are two east copies and north — south is never among
    them; merging the copies (d = 50 m) gives east, north, south; a d merging everything gives one
    path. The cross-fitted choice is 50 m."""
    rng = np.random.default_rng(SEED)
    N = 300
    cands = [_line(90, o) for o in (0.0, 4.0, 8.0, 12.0, 16.0)] + [_line(0), _line(180)]
    paths = np.stack(cands)[None].repeat(N, 0)
    src = np.tile(np.array([0, 0, 0, 0, 0, 1, 2]), (N, 1))
    weight = np.tile(np.array([0.2] * 5 + [1.0, 1.0]), (N, 1))
    pool = CandidatePool(paths, src, weight)
    u = rng.random(N)
    pick = np.where(u < 0.7, 0, np.where(u < 0.9, 5, 6))
    fut = paths[np.arange(N), pick] + rng.normal(0, 40.0, (N, LA.size, 3))
    d, table = choose_resolution(pool, fut, np.zeros(N, np.int64), np.arange(N) % 30, 3, grid=(0.0, 50.0, 5000.0))
    assert d == 50.0 and table[50.0] < table[0.0] and table[50.0] < table[5000.0]
    with pytest.raises(ValueError, match="groups"):
        choose_resolution(pool, fut, np.zeros(N, np.int64), np.arange(N - 1), 3)


# ---------------------------------------------------------------------- runway prior
@pytest.fixture(scope="module")
def kbtp():
    return load_airport("KBTP")


def _wind_table(kbtp, w_along, scene):
    e0, e1 = kbtp.runway_ends[0], kbtp.runway_ends[1]
    u = np.asarray(e1.threshold) - np.asarray(e0.threshold)
    u = u / np.hypot(*u)
    w = np.asarray(w_along, float)
    return pd.DataFrame({"flight_id": [f"f{i}" for i in range(w.size)], "t": np.arange(w.size, dtype=float) * 60.0,
                         "east_m": 0.0, "north_m": 0.0, "alt_m": 500.0, "wind_east_mps": w * u[0],
                         "wind_north_mps": w * u[1], "scene": scene})


def test_runway_state_persists_up_to_the_tailwind_limit(kbtp):
    lim = TAILWIND_LIMIT_MPS
    assert lim == pytest.approx(5.0 * KT)
    # day 1: calm, easterly (08), light westerly tailwind (kept), strong westerly (26), calm, light easterly (kept)
    w = [0.0, -1.0, 0.9 * lim, 1.1 * lim, 0.0, -0.9 * lim, -1.2 * lim]
    df = _wind_table(kbtp, w, scene=np.arange(7))
    st = runway_state_from_wind(df, kbtp, calm_runway="26")
    assert list(st) == ["26", "08", "08", "26", "26", "26", "08"]
    # a new day (frames restart) starts over: the first non-calm wind picks the runway into it
    d2 = _wind_table(kbtp, [0.2, 1.0, -0.9 * lim], scene=[10, 11, 12])
    d2["t"] = [0.0, 60.0, 120.0]
    both = pd.concat([df, d2.assign(flight_id=lambda x: "g" + x["flight_id"])], ignore_index=True)
    st2 = runway_state_from_wind(both, kbtp, calm_runway="08")
    assert list(st2[7:]) == ["08", "26", "26"]
    # per-flight majority, and the rule without persistence
    p = runway_from_wind(df, kbtp, calm_runway="26")
    assert p["f2"] == "08" and p["f4"] == "26"
    p0 = runway_from_wind(df, kbtp, calm_runway="26", persistence=False)
    assert p0["f2"] == "26" and p0["f4"] == "26" and p0["f5"] == "08"
    # rows in any order give the same states (sorted by day and time inside)
    perm = np.random.default_rng(SEED).permutation(len(df))
    np.testing.assert_array_equal(runway_state_from_wind(df.iloc[perm], kbtp, "26"), st[perm])
    with pytest.raises(ValueError, match="calm_mps"):
        runway_state_from_wind(df, kbtp, "26", calm_mps=3.0, tailwind_limit_mps=1.0)


def test_runway_state_without_scene_column(kbtp):
    df = _wind_table(kbtp, [-2.0, 1.0], scene=0).drop(columns="scene")
    df["flight_id"] = ["a", "b"]  # no scene → each flight its own history
    assert list(runway_state_from_wind(df, kbtp, "08")) == ["08", "26"]


def test_targets_marks_misses():
    m = {"trajair_protocol": {"minADE5_km": 0.8, "minFDE5_km": 1.5, "constant_velocity_FDE_km": 4.0},
         "prediction": {"lookahead_s": [0, 60, 120], "rms_error_m": {"learned_pmin_0.05": [1, 2, 3],
                                                                     "state_only": [1, 2, 4], "unlearned": [1, 2, 2]}},
         "runway_from_wind_accuracy": 0.95}
    t = {x["name"]: x["met"] for x in targets(m)}
    assert t["minADE5 (km)"] is False and t["constant velocity FDE / minFDE5 at 120 s"] is True
    assert t["runway_from_wind_accuracy"] is True
    assert t["RMS: learned (p_min 0.05) < state-only at every look-ahead > 60 s"] is True
    assert t["RMS: learned (p_min 0.05) < FAA pattern (unlearned) at every look-ahead > 60 s"] is False
    m["trajair_protocol"]["minADE5_km"] = float("nan")
    assert {x["name"]: x["met"] for x in targets(m)}["minADE5 (km)"] is None


def test_renamed_directory_gives_the_same_answers(tmp_path, kbtp):
    """Nothing depends on file names: the fixture copied under other names (scene numbers shifted,
    agents and segments renamed) gives the same windows, runway prior and labels."""
    for split in ("train", "test"):
        (tmp_path / split).mkdir()
        for i, f in enumerate(sorted((FIXTURE / split).glob("*.txt"))):
            scene = int(f.name.split("_")[0]) + 500
            shutil.copy(f, tmp_path / split / f"{scene}_{i + 40}_{i}_x.txt")
    a, b = read_split(FIXTURE, "train"), read_split(tmp_path, "train")
    assert len(a) == len(b)
    wa, wb = protocol_windows(a, stride=7), protocol_windows(b, stride=7)
    np.testing.assert_array_equal(wa["t0"].to_numpy(), wb["t0"].to_numpy())
    ra, rb = runway_from_wind(a, kbtp, "08"), runway_from_wind(b, kbtp, "08")
    assert sorted(ra.to_numpy()) == sorted(rb.to_numpy())
    assert sorted(runway_in_use(a, kbtp).to_numpy()) == sorted(runway_in_use(b, kbtp).to_numpy())
    la_, lb_ = track_labels(a, kbtp), track_labels(b, kbtp)
    assert sorted(la_["operation"]) == sorted(lb_["operation"])


def test_flight_regime_and_gated_weights():
    hp = 300.0
    obs = np.stack([_turning_obs(0.0, speed=s_)[0][0] for s_ in (20.0, 50.0, 20.0, 50.0)])
    obs[:, :, 2] = np.array([50.0, 50.0, 300.0, 1000.0])[:, None]
    np.testing.assert_array_equal(flight_regime(obs, hp), [0, 1, 2, 5])
    with pytest.raises(ValueError, match="pattern_altitude_m"):
        flight_regime(obs, 0.0)
    # regime 0 follows source 0, regime 1 source 1: gated weights separate them, the prior shrinks
    rng = np.random.default_rng(SEED)
    pool, fut, _ = _synthetic_pool(rng, 1200, 1.0)
    reg = np.repeat([0, 1], 600)
    fut[600:] = pool.paths[600:, 1] + rng.normal(0, 30.0, fut[600:].shape)
    rw = fit_regime_weights(pool, fut, reg, prior_windows=50.0)
    assert rw.overall.pi[0] == pytest.approx(0.5, abs=0.05)
    assert rw.by_regime[0].pi[0] > 0.9 and rw.by_regime[1].pi[1] > 0.9
    strong = fit_regime_weights(pool, fut, reg, prior_windows=1e6)  # the prior dominates → overall weights
    np.testing.assert_allclose(strong.by_regime[0].pi, strong.overall.pi, atol=1e-3)
    pi = rw.pi_for(np.array([0, 1, 4]))  # regime 4 unseen → overall
    np.testing.assert_allclose(pi[2], rw.overall.pi)
    w = pool.mixture_weights(rw.pi_for(reg))
    assert w[0, 0] > 0.9 and w[-1, 1] > 0.9
    assert set(rw.to_dict()["by_regime"]) == {"low_slow", "low_fast"}
    with pytest.raises(ValueError, match="regime must be"):
        fit_regime_weights(pool, fut, reg[:10])


def test_strict_predictions_n_jobs_independent():
    """Chunks of windows are independent: a process pool gives the same rows (FAA-pattern model:
    nothing to learn)."""
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.extraction import estimator_config_for
    from hier_intent.learning.experiments.trajair_protocol import strict_predictions, window_arrays

    tr = read_split(FIXTURE, "train")
    w = protocol_windows(tr, stride=15)
    assert len(w) >= 4
    r, _, _ = window_arrays(w)
    cfg = estimator_config_for(tr)
    kw = dict(p_min=0.05, p_cl_min=1e-4, tau_cl=10.0, chunk=max(1, len(w) // 3))
    a = strict_predictions(faa_pattern_model("KBTP"), r, w["start"].to_numpy(), 11, cfg, n_jobs=1, **kw)
    b = strict_predictions(faa_pattern_model("KBTP"), r, w["start"].to_numpy(), 11, cfg, n_jobs=2, **kw)
    assert set(a["window"]) == set(range(len(w)))
    pd.testing.assert_frame_equal(a, b)
