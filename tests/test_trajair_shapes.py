"""Transition shapes (learning/transition_shapes.py), the loop limit of the trajectory generator,
and the ablation / loop-share pieces of the TrajAir protocol (issue 22)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp

from hier_intent.inference.matching import Kinematics, ModelArrays
from hier_intent.inference.search import SearchParams, uninformed_search
from hier_intent.inference.trajectory import SHAPES_KEY, TrajectoryParams, build_trajectories, turn_limits, turn_to
from hier_intent.learning.experiments.trajair_predict import (SOURCES, CandidatePool, restrict_pool, turning_deg)
from hier_intent.learning.transition_shapes import TransitionShapes, attach_shapes
from hier_intent.model import HorizontalMode, NavigationState, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.units import DEG

STD = 3.0 * DEG


def chain_model(points, sd_h=100.0, sd_v=10.0):
    """States at ``points`` (k, 3) in a chain 0 → 1 → … → k−1 (last absorbing)."""
    pts = np.asarray(points, float)
    k = len(pts)
    states = [NavigationState(i, TCPKind.TURN_START, pts[i], sd_h ** 2, sd_v ** 2, f"s{i}") for i in range(k)]
    P = np.zeros((k, k))
    for i in range(k - 1):
        P[i, i + 1] = 1.0
    P[k - 1, k - 1] = 1.0
    return NavigationModel(states, sp.csr_array(P), np.full(k, 1.0 / k), sp.identity(k, format="csr"), "thesis")


def straight_tracks(model, speed=40.0, n_flights=6):
    """Flights along the chain's straight legs at constant ground speed, 1-s reports."""
    pts = model.means
    rows = []
    for f in range(n_flights):
        t0 = 0.0
        for a, b in zip(pts[:-1], pts[1:]):
            d = np.linalg.norm(b[:2] - a[:2])
            n = int(d / speed)
            s = np.arange(n) / n
            seg = a[None] + s[:, None] * (b - a)[None]
            rows.append(pd.DataFrame({"flight_id": f"f{f}", "t": t0 + np.arange(n), "east_m": seg[:, 0],
                                      "north_m": seg[:, 1], "alt_m": seg[:, 2]}))
            t0 += n
    return pd.concat(rows, ignore_index=True)


@pytest.fixture(scope="module")
def chain():
    return chain_model([[0, 0, 300], [0, 4000, 300], [4000, 4000, 500]])


def test_shapes_of_straight_legs(chain):
    tr = straight_tracks(chain)
    sh = TransitionShapes(min_samples=3).fit(chain, tr)
    assert set(sh.transitions_) == {(0, 1), (1, 2)}
    for key in ((0, 1), (1, 2)):
        v = sh.transitions_[key]
        assert v["n"] == 6
        assert np.allclose([x for x in v["speed_mps"][0] if x is not None], 40.0, atol=0.6)
        assert abs(v["turn_deg"][0]) < 1e-6 and v["max_abs_turn_deg"] < 1e-6
    # the climb of the second leg: 200 m over ~4,000 m at 40 m/s ≈ 2 m/s
    assert np.nanmean([x for x in sh.transitions_[(1, 2)]["climb_rate_mps"][0] if x is not None]) == \
        pytest.approx(2.0, rel=0.05)
    assert sh.states_[0]["heading_deg"][0] == pytest.approx(0.0, abs=1e-6)  # flown north from s0
    assert sh.states_[1]["speed_mps"][0] == pytest.approx(40.0, abs=1.0)


def test_shapes_record_round_trip(chain, tmp_path):
    sh = TransitionShapes(min_samples=3).fit(chain, straight_tracks(chain))
    m = attach_shapes(chain, sh)
    path = m.save(tmp_path / "m.json")
    back = TransitionShapes.from_record(NavigationModel.load(path).learner[SHAPES_KEY])
    assert back.transitions_ == sh.transitions_ and back.get_params() == sh.get_params()
    with pytest.raises(ValueError, match="version"):
        TransitionShapes.from_record({**sh.to_record(), "version": 99})
    with pytest.raises(ValueError, match="columns"):
        TransitionShapes().fit(chain, pd.DataFrame({"t": [0.0]}))


def test_turn_to_loops_behind_and_the_limit_skips_them():
    """A state 300 m behind needs a turn of > 300° (a loop); with learned shapes whose flights
    never turned there, the leg is skipped; without shapes the trajectory is the thesis's."""
    leg = turn_to(np.zeros((1, 2)), np.zeros(1), np.array([[0.0, -300.0]]), np.array([STD]), np.array([40.0]),
                  6 * DEG)
    assert np.degrees(leg["omega"][0] * leg["tau_a"][0]) > 300.0
    m = chain_model([[0, 2000, 300], [0, 1700, 300], [0, -3000, 300]])
    kin = Kinematics(np.array([[0.0, 0.0, 300.0]]), np.array([[0.0, 40.0, 0.0]]), np.array([40.0]), np.zeros(1),
                     np.zeros(1), np.zeros(1), np.full(1, int(HorizontalMode.CV), np.int8), np.zeros(1, np.int8))
    ma = ModelArrays.from_model(m)
    p1 = np.array([[1.0, 0.0, 0.0]])
    ps = uninformed_search(ma, p1, kin.position, TrajectoryParams().speed(kin.speed), SearchParams(p_min=0.5, t_max=1e5))
    plain = build_trajectories(ma, ps, kin)
    assert not plain.skipped.any()
    rec = {"version": 1, "transitions": {"0>1": {"max_abs_turn_deg": 10.0}}}
    ms = m.__class__(m.states, m.transitions, m.initial, m.observation, m.airport, learner={SHAPES_KEY: rec})
    ma_s = ModelArrays.from_model(ms)
    lim = turn_limits(ma_s, TrajectoryParams())
    assert lim is not None and np.degrees(lim[0][0, 1]) == pytest.approx(300.0)
    shaped = build_trajectories(ma_s, ps, kin)
    assert shaped.skipped[0, 1]  # s0 → s1 would loop: skipped
    la = np.arange(10.0, 121.0, 10.0)
    t_plain = turning_deg(kin.position, plain.positions(la))
    t_shaped = turning_deg(kin.position, shaped.positions(la))
    assert t_shaped[0] < t_plain[0] and t_shaped[0] < 300.0
    off = build_trajectories(ma_s, ps, kin, TrajectoryParams(loop_limit_deg=None))
    np.testing.assert_array_equal(off.positions(la), plain.positions(la))


def test_turning_deg_of_an_arc_and_a_line():
    t = np.arange(1, 13) * 10.0
    w, V = 3.0 * DEG, 40.0
    R = V / w
    arc = np.stack([R * np.sin(w * t), R * (1 - np.cos(w * t)), 0 * t], -1)
    # chords at 10-s steps: from the heading of the first chord (15°) to the last (345°)
    assert turning_deg(np.zeros(3), arc) == pytest.approx(330.0)
    line = np.stack([0 * t, V * t, 0 * t], -1)
    assert turning_deg(np.zeros(3), line) == pytest.approx(0.0)
    hold = np.zeros((12, 3))  # at rest: no heading, no turn
    assert turning_deg(np.zeros(3), hold) == 0.0


def test_restrict_pool_keeps_the_mode_only_fallback():
    src = np.array([[0, 2, 3, -1], [2, 3, 4, -1]])  # window 1 has no intent candidate
    pool = CandidatePool(np.zeros((2, 4, 12, 3)), src, np.where(src >= 0, 1.0, 0.0))
    r = restrict_pool(pool, ("intent",))
    assert r.source.tolist() == [[0, -1, -1, -1], [2, -1, -1, -1]]
    assert restrict_pool(pool, SOURCES).source.tolist() == src.tolist()
    with pytest.raises(ValueError, match="unknown"):
        restrict_pool(pool, ("nope",))
