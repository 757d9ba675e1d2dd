import numpy as np
import pytest

from hier_intent import model as m
from hier_intent.units import DEG, FPM


def test_adsb_error_model_table_3_1():
    e = m.ADSBErrorModel()
    assert e.correlation == pytest.approx(0.9966, abs=1e-4)
    assert e.position_radial_sd == pytest.approx(12.26, abs=0.01)
    # Table 3.1 prints 1.01 m / 0.10 m/s from a rounded to 0.9966; exp(-1/300) gives 0.999 / 0.0999.
    assert e.position_driving_sd == pytest.approx(1.01, abs=0.015)
    assert e.velocity_radial_sd == pytest.approx(1.23, abs=0.01)
    assert e.velocity_driving_sd == pytest.approx(0.10, abs=0.005)


def test_transition_convention_rows_are_from_states():
    # Asymmetric: from CV the chain almost always stays; from CT it almost always leaves.
    P = np.array([[0.99, 0.01], [0.7, 0.3]])
    m.check_transition_matrix(P)
    # p(next = CT | now = CV) is P[CV, CT].
    assert P[m.HorizontalMode.CV, m.HorizontalMode.CT] == 0.01
    dist = np.array([1.0, 0.0]) @ P  # one step from CV
    assert dist == pytest.approx([0.99, 0.01])
    with pytest.raises(ValueError, match="rows must sum to 1"):
        m.check_transition_matrix(P.T)
    with pytest.raises(ValueError):
        m.ModeTransitionModel(horizontal=P.T)


def test_mode_rule():
    m_h, m_v = m.mode_from_rates([0.0, 1.4 * DEG, 1.6 * DEG, -3 * DEG], [0.0, 150 * FPM, -250 * FPM, 300 * FPM])
    assert m_h.tolist() == [0, 0, 1, 1]
    assert m_v.tolist() == [0, 0, 1, 1]


def test_dbn_structure_is_acyclic_within_a_slice():
    parents = {k: [p for p in v if "[k-1]" not in p] for k, v in m.DBN_STRUCTURE.items()}
    order, seen = [], set()
    while len(order) < len(parents):
        ready = [k for k in parents if k not in seen and all(p in seen for p in parents[k])]
        assert ready, "cycle in DBN_STRUCTURE"
        order += ready
        seen |= set(ready)
    assert order[0] == "behavior" and order[-1] == "observation"
