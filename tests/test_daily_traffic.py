"""``simulate --traffic daily`` and ``--start/--days``: UTC timestamps, an operation mix that depends on
local time and day of week, the wind deciding the runway, and the other traffics left unchanged."""

import hashlib

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2_contingency

from hier_intent.airports import load_airport
from hier_intent.cli import main
from hier_intent.context import TAILWIND_LIMIT_MPS, context_features
from hier_intent.io import check_truth_matches
from hier_intent.simulator.core import simulate_dataset
from hier_intent.simulator.daily import (KINDS, DailySchedule, local_days, schedule_flights, simulate_daily,
                                         spread_start_times, time_band)
from hier_intent.units import time_seconds

SEED = 20261220


@pytest.fixture(scope="module")
def thesis():
    return load_airport("thesis")


@pytest.fixture(scope="module")
def plan(thesis):
    """A large schedule (no flying: only the draws of start, kind, chain, wind and runway)."""
    return schedule_flights(thesis, 3000, 200, np.random.default_rng(SEED), days=14)


#: The flown fixture uses only the short "transit" kind (the flight time bounds the test time); the
#: mix itself is tested on the schedule.
SHORT = DailySchedule(kind_weights={k: (0.0, 1.0, 0.0) for k in DailySchedule().kind_weights})


def _daily(thesis):
    return simulate_daily(thesis, 2, 1, np.random.default_rng(SEED), start="2026-03-06T12:00Z", days=3,
                          schedule=SHORT)


@pytest.fixture(scope="module")
def daily(thesis):
    return _daily(thesis)


def test_timestamps_are_utc_and_span_the_local_days(daily, plan, thesis):
    for frame in (daily.reports, daily.truth):
        assert isinstance(frame["t"].dtype, pd.DatetimeTZDtype) and str(frame["t"].dt.tz) == "UTC"
    check_truth_matches(daily.reports, daily.truth)
    # a flight's reports are 1 s apart from its start; starts fall in 07:00–20:00 local on the 3 days
    first = daily.reports.groupby("flight_id")["t"].min().dt.tz_convert(thesis.timezone)
    days = local_days("2026-03-06T12:00Z", 3, thesis.timezone)
    assert str(days[0].date()) == "2026-03-07"  # the first local midnight after the start
    assert set(first.dt.date.astype(str)) <= {str(d.date()) for d in days}
    assert ((first.dt.hour >= 7) & (first.dt.hour < 20)).all()
    step = daily.reports.groupby("flight_id")["t"].diff().dropna() / pd.Timedelta(seconds=1)
    np.testing.assert_allclose(step, 1.0)
    # the large schedule covers all 14 days, in local opening hours, through the March DST change
    loc = plan.start_utc.tz_convert(thesis.timezone)
    assert len(set(loc.date)) == 14 and loc.hour.min() >= 7 and loc.hour.max() < 20
    assert daily.meta["traffic"] == "daily" and daily.meta["time"] == "utc"


def test_operation_mix_differs_between_weekend_morning_and_weekday_midday(plan):
    n = len(plan.kind)
    cell = pd.Series(plan.day_type[:n] + "/" + plan.band[:n])
    wm, wd = (cell == "weekend/morning").to_numpy(), (cell == "weekday/midday").to_numpy()
    table = np.array([[np.sum(plan.kind[m] == k) for k in KINDS] for m in (wm, wd)])
    assert table.sum(axis=1).min() >= 200  # enough flights in both cells
    assert chi2_contingency(table).pvalue < 1e-12
    # the drawn kind matches the schedule's weights (binomial 4-sigma band) ...
    for m, key in ((wm, ("weekend", "morning")), (wd, ("weekday", "midday"))):
        p = np.asarray(DailySchedule().kind_weights[key])
        share = table[0 if key[0] == "weekend" else 1] / m.sum()
        assert np.all(np.abs(share - p) <= 4.0 * np.sqrt(p * (1 - p) / m.sum()))
    # ... and the flown chains follow: touch-and-goes on weekend mornings, few at weekday midday
    tg = np.array(["touch_and_go" in s for s in plan.sequences])
    assert tg[wm].mean() > 2.0 * tg[wd].mean()


def test_departure_direction_depends_on_the_hour(plan):
    dep = pd.Series([s[-1] for s in plan.sequences])
    band = pd.Series(plan.band[:len(dep)])
    share = lambda b, d: float((dep[band == b] == d).sum() / dep[band == b].str.startswith("depart").sum())  # noqa: E731
    assert share("morning", "depart_straight") > 2.0 * share("afternoon", "depart_straight")
    assert share("afternoon", "depart_downwind") > 2.0 * share("morning", "depart_downwind")


def test_runway_follows_the_wind_rule(plan, thesis, daily):
    hour = np.asarray((plan.start_utc - plan.hours[0]) // pd.Timedelta(hours=1), int)
    np.testing.assert_array_equal(plan.runway, plan.hourly_runway[hour])
    np.testing.assert_array_equal(plan.wind, plan.hourly[hour])
    # ICAO: never a tailwind above 5 kt on the runway in use
    d = {e.name: np.asarray(e.direction) for e in thesis.runway_ends}
    open_ = np.asarray(time_band(plan.hours.tz_convert(thesis.timezone).hour)) != "night"
    tail = np.array([w @ d[r] for w, r in zip(plan.hourly[open_], plan.hourly_runway[open_])])
    assert tail.max() <= TAILWIND_LIMIT_MPS + 1e-12 and set(plan.hourly_runway[open_]) == {"09", "27"}
    # the context encoder's rule, run on the flights' own wind columns, mostly agrees (its history
    # is the flights' winds in time order, the simulator's the hourly wind)
    r = pd.DataFrame({"flight_id": [f"f{k}" for k in range(len(plan.start_utc))], "t": plan.start_utc,
                      "wind_east_mps": plan.wind[:, 0], "wind_north_mps": plan.wind[:, 1]})
    f = context_features(r, thesis, "runway")
    derived = np.array([f.feature_names[k].split("=")[1] for k in f.X.argmax(axis=1)])
    assert np.mean(derived == plan.runway) >= 0.95
    # the flown operations use the runway the reports carry
    ops = daily.truth[daily.truth["operation"] != "random"].groupby("flight_id")["runway"].first()
    carried = daily.reports.groupby("flight_id")["runway"].first()
    assert (ops == carried.reindex(ops.index)).all()


def test_reports_carry_the_context_columns(daily, thesis):
    assert {"wind_east_mps", "wind_north_mps", "runway"} <= set(daily.reports.columns)
    assert {"kind", "band", "day_type", "goal", "operation"} <= set(daily.truth.columns)
    assert "kind" not in daily.reports.columns  # truth stays out of the reports
    f = context_features(daily.reports, thesis, "wind,time_of_day,day_of_week,runway")
    assert f.X.shape == (daily.reports["flight_id"].nunique(), 7) and np.isfinite(f.X).all()


def test_same_seed_same_data(daily, thesis, plan):
    again = _daily(thesis)
    pd.testing.assert_frame_equal(again.reports, daily.reports)
    pd.testing.assert_frame_equal(again.truth, daily.truth)
    p2 = schedule_flights(thesis, 3000, 200, np.random.default_rng(SEED), days=14)
    assert p2.sequences == plan.sequences and p2.start_utc.equals(plan.start_utc)
    np.testing.assert_array_equal(p2.hourly, plan.hourly)
    p3 = schedule_flights(thesis, 3000, 200, np.random.default_rng(SEED + 1), days=14)
    assert not p3.start_utc.equals(plan.start_utc)


def _digest(frame):
    return hashlib.sha256(np.ascontiguousarray(frame.select_dtypes("number").to_numpy(float)).tobytes()).hexdigest()


#: SHA-256 of the numeric columns of ``simulate_dataset(thesis, 2, 0, default_rng(SEED), traffic="thesis")``
#: simulated before the daily traffic existed (tests/test_simulator.py pins ``windy``).
THESIS_REPORTS_SHA256 = "133ce962d92fb280d63bffb915c2455c27f3cbb8e9486b51cde6b7710047ac99"
THESIS_TRUTH_SHA256 = "e2ef55212210342d10b63bd01304053b62c1abb4965918ce5d7c79b259997111"


def test_thesis_traffic_unchanged_and_start_spreads_it(thesis):
    ds = simulate_dataset(thesis, 2, 0, np.random.default_rng(SEED), traffic="thesis")
    assert _digest(ds.reports) == THESIS_REPORTS_SHA256 and _digest(ds.truth) == THESIS_TRUTH_SHA256
    assert pd.api.types.is_float_dtype(ds.reports["t"])  # without --start, t stays seconds
    before = ds.reports.copy()
    spread = spread_start_times(ds, "2026-06-01T00:00Z", 2, np.random.default_rng(1))
    assert str(spread.reports["t"].dt.tz) == "UTC"
    pd.testing.assert_frame_equal(spread.reports.drop(columns="t"), before.drop(columns="t"))
    t = pd.Series(time_seconds(spread.reports["t"]), index=spread.reports.index)
    rel = t - t.groupby(spread.reports["flight_id"]).transform("min")
    np.testing.assert_allclose(rel, before["t"] - before.groupby("flight_id")["t"].transform("min"), atol=1e-6)
    start = pd.Timestamp("2026-06-01T00:00Z").timestamp()
    first = t.groupby(spread.reports["flight_id"]).min()
    assert ((first >= start) & (first < start + 2 * 86400)).all()
    check_truth_matches(spread.reports, spread.truth)


def test_simulate_flags_fail_in_one_line(tmp_path, capsys):
    assert main(["simulate", "--traffic", "daily", "--start", "yesterday-ish", "--ops", "1", "--random", "0",
                 "--seed", "1", "--out", str(tmp_path / "d"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--start" in err and len(err.splitlines()) == 1
    assert main(["simulate", "--traffic", "daily", "--days", "0", "--ops", "1", "--random", "0",
                 "--seed", "1", "--out", str(tmp_path / "e"), "--quiet"]) == 2
    assert "--days" in capsys.readouterr().err


def test_written_and_read_back_as_posix_seconds(daily, thesis, tmp_path):
    """The files keep UTC timestamps; the readers give float POSIX seconds with attrs["t0_utc"], so
    every caller that wants seconds gets them and the context still has the absolute time."""
    from hier_intent.io import T0_POSIX, read_dataset, write_dataset

    write_dataset(tmp_path / "d", daily.reports, daily.truth, daily.meta)
    assert pd.read_parquet(tmp_path / "d" / "reports.parquet")["t"].dt.tz is not None
    reports, truth, meta = read_dataset(tmp_path / "d")
    for frame in (reports, truth):
        assert pd.api.types.is_float_dtype(frame["t"]) and frame.attrs["t0_utc"] == T0_POSIX
    np.testing.assert_array_equal(reports["t"], time_seconds(daily.reports["t"]))
    check_truth_matches(reports, truth)
    names = "wind,time_of_day,day_of_week,season,runway"
    np.testing.assert_allclose(context_features(reports, thesis, names).X,
                               context_features(daily.reports, thesis, names).X, atol=1e-9)
