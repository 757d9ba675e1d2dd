"""Data I/O: parquet reports, data sets, tracks, OpenSky reader, validation (one test per bad input)."""

import json
import logging

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.io import (REPORT_COLUMNS, DataValidationError, Track, ValidationReport,
                            read_dataset, read_opensky, read_reports, tracks_from_reports,
                            validate_reports, write_dataset, write_reports)
from hier_intent.measurement import simulate_reports
from hier_intent.model import Behavior
from hier_intent.plotting import plot_flights
from hier_intent.simulator.trajectory import TrueTrajectory, truth_frame
from hier_intent.units import FT, KT, FPM

SEED = 7


def reports(n_flights=2, k=60, velocity=True):
    """A clean reports table: straight flights at 50 m/s, 1 s reports."""
    rows = []
    for j in range(n_flights):
        t = 1000.0 * j + np.arange(k, dtype=float)
        rows.append(pd.DataFrame({
            "flight_id": f"f{j}", "t": t, "east_m": -2000.0 + 50.0 * np.arange(k),
            "north_m": 300.0 * j + np.zeros(k), "alt_m": np.full(k, 300.0),
            "v_east_mps": np.full(k, 50.0) if velocity else np.nan,
            "v_north_mps": np.zeros(k) if velocity else np.nan}))
    return pd.concat(rows, ignore_index=True)


# ---------------------------------------------------------------- parquet and data sets

def test_reports_roundtrip_keeps_airport_extras_and_values(tmp_path):
    df = reports()
    df["wind_east_mps"] = 3.0
    df.attrs["airport"] = "thesis"
    p = write_reports(df, tmp_path / "r.parquet")
    back = read_reports(p)
    assert back.attrs["airport"] == "thesis"
    assert isinstance(back.attrs["validation"], ValidationReport) and back.attrs["validation"].ok
    assert list(back.columns) == list(df.columns)
    for c in REPORT_COLUMNS[1:]:
        assert np.array_equal(back[c].to_numpy(float), df[c].to_numpy(float))
    assert list(back["flight_id"]) == list(df["flight_id"])
    # the airport is in the parquet schema metadata itself
    import pyarrow.parquet as pq

    meta = json.loads(pq.read_schema(p).metadata[b"hier_intent"])
    assert meta["airport"] == "thesis" and meta["format"] == "hier-intent-reports"


def test_write_reports_needs_an_airport_and_the_columns(tmp_path):
    with pytest.raises(ValueError, match="airport"):
        write_reports(reports(), tmp_path / "r.parquet")
    with pytest.raises(DataValidationError, match="lacks columns"):
        write_reports(reports().drop(columns="alt_m"), tmp_path / "r.parquet", airport="thesis")


def test_read_reports_validates_on_read(tmp_path):
    df = reports()
    df.loc[5, "t"] = df.loc[4, "t"]  # duplicate time
    p = write_reports(df, tmp_path / "r.parquet", airport="thesis")
    back = read_reports(p)
    assert back.attrs["validation"].has("duplicate_time") and len(back) == len(df) - 1
    with pytest.raises(DataValidationError, match="duplicate_time"):
        read_reports(p, on_invalid="raise")
    assert len(read_reports(p, validate=False)) == len(df)
    with pytest.raises(FileNotFoundError):
        read_reports(tmp_path / "missing.parquet")


def _trajectories(k=40):
    out = []
    for j in range(3):
        t = np.arange(k, dtype=float)
        z = np.zeros(k)
        out.append(TrueTrajectory(f"s{j}", t, 60.0 * t, z + 100.0 * j, np.full(k, 250.0),
                                  np.full(k, 60.0), z.copy(), z.copy(), np.full(k, 60.0),
                                  np.full(k, np.pi / 2), z.copy(), np.zeros(k, bool),
                                  Behavior.NON_COMPLYING, operation="random"))
    return out


def test_dataset_roundtrip(tmp_path):
    trs = _trajectories()
    rep = simulate_reports(trs, np.random.default_rng(SEED))
    truth = truth_frame(trs)
    meta = {"airport": "thesis", "seed": SEED, "n_flights": np.int64(3)}
    write_dataset(tmp_path / "ds", rep, truth, meta)
    assert {p.name for p in (tmp_path / "ds").iterdir()} == {"reports.parquet", "truth.parquet", "meta.json"}
    r2, t2, m2 = read_dataset(tmp_path / "ds")
    assert m2 == {"airport": "thesis", "seed": SEED, "n_flights": 3}
    assert r2.attrs["airport"] == "thesis" and r2.attrs["validation"].ok
    pd.testing.assert_frame_equal(r2.reset_index(drop=True), rep, check_dtype=False, check_like=False)
    assert list(t2.columns) == list(truth.columns) and len(t2) == len(truth)
    write_dataset(tmp_path / "nt", rep, None, {"airport": "thesis"})
    assert read_dataset(tmp_path / "nt")[1] is None
    with pytest.raises(ValueError, match="airport"):
        write_dataset(tmp_path / "x", rep, None, {})
    with pytest.raises(FileNotFoundError):
        read_dataset(tmp_path / "nothing")


# ---------------------------------------------------------------- tracks

def test_tracks_from_reports_splits_in_order_and_keeps_extras():
    df = reports(3, 20)
    df["wind_east_mps"] = np.arange(len(df), dtype=float)
    df = df.iloc[np.r_[20:40, 0:20, 40:60]]  # flight order f1, f0, f2
    tracks = tracks_from_reports(df)
    assert [tr.flight_id for tr in tracks] == ["f1", "f0", "f2"]
    tr = tracks[0]
    assert isinstance(tr, Track) and len(tr) == 20 and tr.has_velocity
    assert tr.position.shape == (20, 3) and tr.velocity.shape == (20, 2)
    assert np.array_equal(tr.extra["wind_east_mps"], np.arange(20, 40, dtype=float))
    assert tr.duration == pytest.approx(19.0)
    no_v = tracks_from_reports(reports(1, 5, velocity=False))[0]
    assert not no_v.has_velocity and np.all(np.isnan(no_v.v_east))


def test_tracks_from_reports_refuses_unsorted_rows():
    df = reports(1, 10).iloc[::-1]
    with pytest.raises(DataValidationError, match="validate_reports"):
        tracks_from_reports(df)


# ---------------------------------------------------------------- validation: one test per bad input

def test_clean_reports_pass_unchanged():
    df = reports()
    clean, rep = validate_reports(df)
    assert rep.ok and rep.n_rows_out == len(df) and rep.n_flights_out == 2
    pd.testing.assert_frame_equal(clean, df)


def test_missing_column_raises():
    with pytest.raises(DataValidationError, match="lacks columns"):
        validate_reports(reports().drop(columns="v_north_mps"))


def test_non_numeric_column_raises():
    df = reports()
    df["alt_m"] = "high"
    with pytest.raises(DataValidationError, match="alt_m must be numeric"):
        validate_reports(df)


def test_nan_position_rows_are_dropped_and_recorded():
    df = reports()
    df.loc[[3, 70], "east_m"] = np.nan
    df.loc[10, "alt_m"] = np.inf
    clean, rep = validate_reports(df)
    assert rep.rows("nan_value") == 3 and len(clean) == len(df) - 3
    assert np.all(np.isfinite(clean[["east_m", "north_m", "alt_m"]].to_numpy()))
    issue = [i for i in rep.issues if i.check == "nan_value"][0]
    assert set(issue.flight_ids) == {"f0", "f1"} and "east_m: 2" in issue.detail


def test_nan_flight_id_and_time_are_dropped_and_recorded():
    df = reports()
    df.loc[2, "flight_id"] = None
    df.loc[8, "t"] = np.nan
    clean, rep = validate_reports(df)
    assert rep.rows("nan_value") == 2 and len(clean) == len(df) - 2
    assert clean["flight_id"].notna().all()


def test_partial_velocity_is_set_nan():
    df = reports()
    df.loc[4, "v_north_mps"] = np.nan
    clean, rep = validate_reports(df)
    assert rep.rows("partial_velocity") == 1
    assert np.isnan(clean.loc[4, "v_east_mps"]) and len(clean) == len(df)


def test_non_monotonic_times_are_sorted():
    df = reports()
    df = df.iloc[np.r_[0:10, 12, 11, 10, 13:len(df)]].reset_index(drop=True)
    clean, rep = validate_reports(df)
    assert rep.has("non_monotonic") and rep.issues[0].flight_ids == ("f0",)
    assert clean.groupby("flight_id")["t"].apply(lambda s: s.is_monotonic_increasing).all()
    assert len(clean) == len(df)


def test_interleaved_flights_are_not_an_error():
    df = reports().sort_values("east_m", kind="stable").reset_index(drop=True)  # f0, f1 alternate
    clean, rep = validate_reports(df)
    assert rep.ok and list(clean["flight_id"].unique()) == ["f0", "f1"]


def test_duplicate_timestamps_keep_the_first():
    df = reports()
    dup = df.iloc[[5]].copy()
    dup["east_m"] += 500.0
    df = pd.concat([df.iloc[:6], dup, df.iloc[6:]], ignore_index=True)
    clean, rep = validate_reports(df)
    assert rep.rows("duplicate_time") == 1 and "1 dropped rows had a different position" in rep.issues[0].detail
    assert clean.loc[5, "east_m"] == df.loc[5, "east_m"] and len(clean) == len(df) - 1


def test_gap_splits_the_flight_with_a_suffix():
    df = reports(1, 60)
    df.loc[30:, "t"] += 100.0  # 101 s silence
    df.loc[30:, "east_m"] += 5000.0
    clean, rep = validate_reports(df, max_gap_s=30.0)
    assert rep.rows("gap") == 1
    assert list(clean.groupby("flight_id", sort=False).size().items()) == [("f0", 30), ("f0#1", 30)]
    _, rep2 = validate_reports(df, max_gap_s=200.0)
    assert rep2.ok


def test_speed_above_250kt_drops_the_velocity():
    df = reports()
    df.loc[7, "v_east_mps"] = 260.0 * KT
    clean, rep = validate_reports(df)
    assert rep.rows("speed_limit") == 1 and len(clean) == len(df)
    assert np.isnan(clean.loc[7, "v_east_mps"]) and np.isnan(clean.loc[7, "v_north_mps"])


def test_altitude_outside_the_airspace_is_dropped():
    df = reports()
    df.loc[3, "alt_m"] = 7000.0 * FT  # above the 6,000 ft ceiling of the thesis airport
    df.loc[4, "alt_m"] = -2000.0 * FT  # far below the field
    clean, rep = validate_reports(df, airport="thesis")
    assert rep.rows("altitude_limit") == 2 and len(clean) == len(df) - 2
    _, rep2 = validate_reports(df.drop(index=4))  # no airport: only physical limits (60,000 ft)
    assert rep2.ok


def test_position_spike_is_dropped():
    df = reports()
    df.loc[20, "north_m"] += 3000.0
    clean, rep = validate_reports(df)
    assert rep.rows("position_spike") == 1 and len(clean) == len(df) - 1
    assert not rep.has("position_jump")


def test_position_jump_splits_the_flight():
    df = reports(1, 40)
    df.loc[20:, "north_m"] += 3000.0
    clean, rep = validate_reports(df)
    assert rep.rows("position_jump") == 1
    assert clean["flight_id"].unique().tolist() == ["f0", "f0#1"]


def test_short_flights_are_dropped_and_recorded():
    df = pd.concat([reports(1, 10), reports(1, 1).assign(flight_id="lone")], ignore_index=True)
    clean, rep = validate_reports(df)
    assert rep.rows("short_flight") == 1 and "lone" not in set(clean["flight_id"])


def test_numeric_flight_ids_become_strings():
    df = reports()
    df["flight_id"] = np.where(df["flight_id"] == "f0", 10, 11)
    clean, rep = validate_reports(df)
    assert rep.has("flight_id_type") and set(clean["flight_id"]) == {"10", "11"}


def test_timestamps_need_a_time_zone():
    df = reports()
    df["t"] = pd.to_datetime(df["t"], unit="s")
    with pytest.raises(DataValidationError, match="time zone"):
        validate_reports(df)
    df["t"] = df["t"].dt.tz_localize("UTC")
    clean, rep = validate_reports(df)
    assert rep.ok
    tr = tracks_from_reports(clean)[0]
    assert tr.t[0] == pytest.approx(0.0) and tr.duration == pytest.approx(59.0)


def test_raise_mode_turns_every_repair_into_an_error():
    df = reports()
    df.loc[3, "east_m"] = np.nan
    with pytest.raises(DataValidationError, match="nan_value"):
        validate_reports(df, on_invalid="raise")
    with pytest.raises(ValueError, match="on_invalid"):
        validate_reports(reports(), on_invalid="ignore")


def test_report_summary_and_dict():
    df = reports()
    df.loc[3, "east_m"] = np.nan
    _, rep = validate_reports(df)
    assert "nan_value: dropped_rows (1 rows" in rep.summary()
    d = rep.to_dict()
    assert json.loads(json.dumps(d))["issues"][0]["check"] == "nan_value"


def test_validation_summary_is_logged_at_debug(caplog):
    df = reports()
    df.loc[3, "east_m"] = np.nan
    with caplog.at_level(logging.INFO, logger="hier_intent.io"):
        validate_reports(df)
    assert not caplog.records  # nothing at the CLI's default level
    with caplog.at_level(logging.DEBUG, logger="hier_intent.io"):
        _, rep = validate_reports(df)
    (record,) = caplog.records
    assert record.levelno == logging.DEBUG and rep.summary() in record.getMessage()


# ---------------------------------------------------------------- OpenSky reader

def _opensky(ap, n=30):
    east = -3000.0 + 100.0 * KT * np.arange(n)  # 100 kt east, as the ground speed and track say
    north = np.full(n, 1000.0)
    lat, lon, _ = ap.frame.to_geodetic(east, north)
    return pd.DataFrame({
        "icao24": "A1B2C3", "timestamp": 1.6e9 + np.arange(n, dtype=float),
        "latitude": lat, "longitude": lon, "altitude": np.full(n, 2248.0),
        "groundspeed": np.full(n, 100.0), "track": np.full(n, 90.0),
        "vertical_rate": np.full(n, -500.0), "callsign": "N123AB"}), east, north


def test_read_opensky_converts_to_enu_and_si():
    ap = load_airport("KBTP")
    src, east, north = _opensky(ap)
    df = read_opensky(src, ap)
    assert df.attrs["airport"] == "KBTP" and df.attrs["validation"].ok
    assert np.allclose(df["east_m"], east, atol=1e-3) and np.allclose(df["north_m"], north, atol=1e-3)
    assert np.allclose(df["alt_m"], 1000.0 * FT)  # 2,248 ft MSL at a 1,248 ft field
    assert np.allclose(df["v_east_mps"], 100.0 * KT) and np.allclose(df["v_north_mps"], 0.0, atol=1e-9)
    assert np.allclose(df["v_up_mps"], -500.0 * FPM)
    assert set(df["flight_id"]) == {"a1b2c3"} and df["callsign"].iloc[0] == "N123AB"


def test_read_opensky_from_csv_and_datetimes(tmp_path):
    ap = load_airport("KBTP")
    src, _, _ = _opensky(ap)
    src.to_csv(tmp_path / "os.csv", index=False)
    a = read_opensky(tmp_path / "os.csv", "KBTP")
    src["timestamp"] = pd.to_datetime(src["timestamp"], unit="s", utc=True)
    b = read_opensky(src, "KBTP")
    assert np.allclose(a["t"], b["t"]) and a["t"].iloc[0] == pytest.approx(1.6e9)


def test_read_opensky_rejects_missing_columns():
    ap = load_airport("KBTP")
    src, _, _ = _opensky(ap)
    with pytest.raises(DataValidationError, match="groundspeed"):
        read_opensky(src.drop(columns="groundspeed"), ap)
    with pytest.raises(FileNotFoundError):
        read_opensky("/nonexistent/file.csv", ap)


# ---------------------------------------------------------------- plotting (simulated data)

def test_plot_flights_with_truth(tmp_path):
    trs = _trajectories()
    rep = simulate_reports(trs, np.random.default_rng(SEED))
    fig = plot_flights(rep, "thesis", truth=truth_frame(trs), path=tmp_path / "p.png", max_flights=2,
                       distance_unit="NM")
    import matplotlib.image as mpimg
    from matplotlib.figure import Figure

    assert isinstance(fig, Figure)
    ax_g, ax_a = fig.axes
    assert ax_g.get_xlabel() == "east (NM)" and len(ax_a.get_lines()) >= 4  # 2 flights + their truth
    img = mpimg.imread(tmp_path / "p.png")
    assert img.shape[0] > 500 and img.shape[1] > 1000
    assert img[..., :3].std() > 0.05  # not blank
    with pytest.raises(ValueError, match="not in the reports"):
        plot_flights(rep, "thesis", flight_ids=["nope"], path=tmp_path / "q.png")
    with pytest.raises(ValueError, match="distance_unit"):
        plot_flights(rep, "thesis", path=tmp_path / "q.png", distance_unit="mi")
