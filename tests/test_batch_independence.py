"""A flight's predictions do not depend on the other flights of the table (issue #14, item 5).

On TrajAir tracks (position-only, resampled to 1 s) the estimator's noise is estimated from the
data (:func:`hier_intent.inference.extraction.estimator_config_for`). The learner estimates it
once, from its training data, and records it in the model file; prediction reuses it
(:meth:`hier_intent.inference.config.IntentConfig.from_model`). Before, ``predict_reports``
re-estimated it from whatever batch it was given, and the batched kernels (BLAS, einsum, the
per-call cumulative sums of ``combine_paths``) rounded differently with the batch: one flight's
predictions moved by metres to kilometres with the other flights of the table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hier_intent.inference.config import ESTIMATOR_KEY, PRESETS, IntentConfig, estimator_to_record
from hier_intent.inference.extraction import estimator_config_for
from hier_intent.inference.tracker import predict_reports
from hier_intent.io import read_trajair
from hier_intent.learning.navigation_learner import NavigationModelLearner
from hier_intent.model import TCPKind

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
KEY = ["flight_id", "t", "path", "lookahead_s"]
XYZ = ["east_m", "north_m", "alt_m"]
LOOKAHEAD = [30.0, 120.0]
EVERY = 5


def _learn(reports, preset: str):
    learner = NavigationModelLearner("KBTP", rng=3, preset=preset, n_init=2, n_jobs=1, n_clusters={
        TCPKind.TURN_START: 3, TCPKind.CLIMB_DESCENT_START: 2, TCPKind.CLIMB_DESCENT_END: 2})
    return learner.fit(reports).model_


@pytest.fixture(scope="module")
def trajair():
    reports = read_trajair(FIXTURE)
    return reports, _learn(reports, "thesis")


@pytest.fixture(scope="module")
def trajair_by_preset(trajair):
    """(reports, model) learned with each preset: the thesis's and the default (recommended)."""
    reports, thesis = trajair
    default = NavigationModelLearner("KBTP", rng=3).preset
    return {"thesis": (reports, thesis), default: (reports, _learn(reports, default))}


def _predict(model, reports, **kw):
    out = predict_reports(model, reports, lookahead_s=LOOKAHEAD, every=EVERY, **kw)
    return out.sort_values(KEY, kind="stable").reset_index(drop=True)


def _max_shift(model, reports, **kw) -> dict:
    """Per flight: max |Δ| (m) between its predictions alone and in the whole table (inf: other rows)."""
    table = _predict(model, reports, **kw)
    out = {}
    for f in reports["flight_id"].unique():
        alone = _predict(model, reports[reports["flight_id"] == f], **kw)
        within = table[table["flight_id"] == f].reset_index(drop=True)
        same_rows = alone[KEY].equals(within[KEY])
        out[f] = (float(np.max(np.abs(alone[XYZ].to_numpy() - within[XYZ].to_numpy()))) if same_rows
                  else float("inf"))
    return out


def test_model_records_the_estimated_noise(trajair):
    reports, model = trajair
    rec = model.learner[ESTIMATOR_KEY]
    assert rec == estimator_to_record(estimator_config_for(reports))  # estimated once, from the training data
    assert rec["h_meas"]["kind"] == "pos" and rec["h_meas"]["white_var"][0] > 3.0 ** 2  # above the 3-m floor
    cfg = IntentConfig.from_model(model)
    assert estimator_to_record(cfg.estimator) == rec
    # a single flight's own estimate differs: the model's is what inference uses, whatever the batch
    one = reports[reports["flight_id"] == reports["flight_id"].iloc[0]]
    assert estimator_to_record(estimator_config_for(one))["h_meas"] != rec["h_meas"]


@pytest.mark.parametrize("preset", PRESETS)
def test_predictions_do_not_depend_on_the_other_flights(trajair_by_preset, preset):
    reports, model = trajair_by_preset[preset]
    assert model.learner["preset"] == preset and ESTIMATOR_KEY in model.learner
    shift = _max_shift(model, reports)
    assert len(shift) == reports["flight_id"].nunique() == 5
    assert max(shift.values()) <= 1e-9, shift


def test_reestimating_the_noise_per_batch_does(trajair):
    """The oracle the test above can fail against: the old default (``estimator="auto"``: the noise
    re-estimated from the table given) moves some flight's predictions."""
    reports, model = trajair
    shift = _max_shift(model, reports, estimator="auto")
    assert max(shift.values()) > 1.0, shift


def test_simulated_adsb_predictions_do_not_depend_on_the_other_flights():
    """The same on simulated ADS-B (position + velocity, 25-ft quantized altitude: the 4×4 residual
    covariance and the quantized filter's sums over cells), with the FAA-pattern model. It records no
    estimator, so the one chosen from the table is used (``resolve_config``): for position + velocity
    ADS-B that is the fixed thesis estimator, which no batch changes."""
    from hier_intent.airports import load_airport
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.simulator.core import simulate_dataset

    reports = simulate_dataset(load_airport("thesis"), 2, 2, np.random.default_rng(11)).reports
    shift = _max_shift(faa_pattern_model("thesis"), reports)
    assert len(shift) == 4 and max(shift.values()) <= 1e-9, shift
