"""hier_intent.context: the context features (wind, local time, day of week, season, runway, user
columns), their encoder's fit / transform / to_dict contract and its one-line errors."""

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hier_intent.airports import load_airport
from hier_intent.context import (CONTEXT_GROUPS, ContextEncoder, ContextFrame, context_features, runway_state,
                                 utc_times, wind_from_metar)
from hier_intent.units import KT


def _reports(times, **cols):
    """One report per time; flights a, b, c, … in order unless ``flight_id`` is given."""
    n = len(times)
    base = {"flight_id": cols.pop("flight_id", [chr(97 + k) for k in range(n)]),
            "t": pd.to_datetime(times, utc=True), "east_m": 0.0, "north_m": 0.0, "alt_m": 300.0,
            "v_east_mps": np.nan, "v_north_mps": np.nan}
    return pd.DataFrame({**base, **cols})


def test_groups_are_named():
    assert {"wind", "time_of_day", "day_of_week", "season", "runway"} <= set(CONTEXT_GROUPS)
    assert CONTEXT_GROUPS["wind"].features == ("wind_east_ms", "wind_north_ms")


def test_local_time_of_day_through_the_dst_change():
    """2026-03-08, America/New_York springs forward at 02:00 EST: 06:30 UTC is 01:30 EST and
    07:30 UTC is 03:30 EDT (an hour of UTC, two hours of wall clock)."""
    r = _reports(["2026-03-08T06:30Z", "2026-03-08T07:30Z", "2026-07-01T16:00Z", "2026-12-01T17:00Z"])
    f = context_features(r, "KBTP", ["time_of_day"])
    h = np.mod(np.arctan2(f.X[:, 0], f.X[:, 1]) * 24.0 / (2 * np.pi), 24.0)
    np.testing.assert_allclose(h, [1.5, 3.5, 12.0, 12.0], atol=1e-9)  # EDT = UTC−4 in July, EST = UTC−5 in Dec
    # the same instants at a field without daylight saving (Queensland, UTC+10)
    g = context_features(r, "YJLC", ["time_of_day"])
    hg = np.mod(np.arctan2(g.X[:, 0], g.X[:, 1]) * 24.0 / (2 * np.pi), 24.0)
    np.testing.assert_allclose(hg, [16.5, 17.5, 2.0, 3.0], atol=1e-9)


def test_weekend_and_weekday_onehot_in_local_time():
    # Friday 2026-06-05 23:30 EDT is Saturday 03:30 UTC: a weekday at the field
    r = _reports(["2026-06-06T03:30Z", "2026-06-06T12:00Z", "2026-06-07T23:00Z", "2026-06-08T04:30Z"])
    f = context_features(r, "KBTP", "day_of_week", weekday_onehot=True)
    assert f.feature_names[0] == "weekend" and f.feature_names[1:] == tuple(
        f"dow={d}" for d in ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun"))
    np.testing.assert_array_equal(f.X[:, 0], [0, 1, 1, 0])  # Fri, Sat, Sun, Mon 00:30 EDT
    np.testing.assert_array_equal(f.X[:, 1:].argmax(axis=1), [4, 5, 6, 0])
    np.testing.assert_array_equal(f.X[:, 1:].sum(axis=1), 1.0)


def test_season_is_day_of_year_on_the_circle():
    r = _reports(["2026-01-01T17:00Z", "2026-07-02T16:00Z", "2028-12-31T17:00Z"])  # 2028 is a leap year
    f = context_features(r, "KBTP", "season")
    np.testing.assert_allclose(f.X[0], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(f.X[1], [np.sin(2 * np.pi * 182 / 365), np.cos(2 * np.pi * 182 / 365)])
    np.testing.assert_allclose(f.X[2], [np.sin(2 * np.pi * 365 / 366), np.cos(2 * np.pi * 365 / 366)])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=4_102_444_800), min_size=1, max_size=20))
def test_time_features_lie_on_the_unit_circle(seconds):
    r = _reports(pd.to_datetime(seconds, unit="s"))
    f = context_features(r, "KBTP", ["time_of_day", "season"], per="report")
    for g in ("time_of_day", "season"):
        np.testing.assert_allclose(np.hypot(*f.columns_of(g).T), 1.0, atol=1e-12)


def test_wind_metar_convention_and_columns():
    e, n = wind_from_metar([270.0, 0.0, 135.0], [10.0, 10.0, 0.0])
    np.testing.assert_allclose(e, [10 * KT, 0.0, 0.0], atol=1e-12)  # a west wind moves the air east
    np.testing.assert_allclose(n, [0.0, -10 * KT, 0.0], atol=1e-12)  # a north wind moves it south
    t = ["2026-06-01T12:00Z", "2026-06-01T13:00Z"]
    a = context_features(_reports(t, wind_dir_deg=[270.0, 90.0], wind_speed_kt=[10.0, 4.0]), "KBTP", "wind")
    b = context_features(_reports(t, wind_east_mps=[10 * KT, -4 * KT], wind_north_mps=[0.0, 0.0]), "KBTP", "wind")
    np.testing.assert_allclose(a.X, b.X, atol=1e-12)


def test_runway_column_or_the_wind_rule():
    th = load_airport("thesis")
    t = [f"2026-06-01T{h:02d}:00Z" for h in range(13, 19)]
    # along-runway wind (+ east: a tailwind on 09): 27 into it, kept through a 4-kt tailwind, 09 past 5 kt
    w = np.array([3.0, 4.0 * KT, -4.0 * KT, -6.0 * KT, 0.0, 2.0])
    r = _reports(t, wind_east_mps=w, wind_north_mps=0.0)
    f = context_features(r, th, "runway", per="report")
    assert f.feature_names == ("runway=09", "runway=27")
    assert [f.feature_names[k][7:] for k in f.X.argmax(axis=1)] == ["27", "27", "27", "09", "09", "09"]
    np.testing.assert_array_equal(runway_state(w, np.zeros(6), np.arange(6.0), "09", "27", "09"),
                                  ["27", "27", "27", "09", "09", "09"])
    given_col = r.assign(runway=["09", "09", "27", "27", "09", "09"])
    g = context_features(given_col, th, "runway", per="report")
    np.testing.assert_array_equal(g.X[:, 1], [0, 0, 1, 1, 0, 0])


def _training():
    t = ["2026-06-06T12:00:00Z", "2026-06-06T12:00:01Z", "2026-06-08T16:00:00Z", "2026-06-09T18:00:00Z"]
    return _reports(t, flight_id=["x", "x", "y", "z"], wind_east_mps=[2.0, 9.0, -3.0, 0.5], wind_north_mps=0.0,
                    operator=["club", "club", "school", None], mass_kg=[900.0, 905.0, 1100.0, 1300.0])


def test_fit_transform_round_trip_and_per_flight_first_report():
    names = ["wind", "time_of_day", "day_of_week", "season", "runway", "operator", "mass_kg"]
    enc = ContextEncoder(names, standardize=True).fit(_training(), "KBTP")
    f = enc.transform(_training(), per="flight")
    assert isinstance(f, ContextFrame) and list(f.index) == ["x", "y", "z"]
    assert f.X.shape == (3, len(f.feature_names)) and f.X.dtype == float
    assert f.groups["operator"] == ("operator=club", "operator=school")
    assert f.columns_of("wind")[0, 0] == 2.0  # the flight's first report
    m = f.columns_of("mass_kg")[:, 0]
    x = np.array([900.0, 1100.0, 1300.0])
    np.testing.assert_allclose(m, (x - x.mean()) / x.std())  # standardised with the training rows
    np.testing.assert_array_equal(f.columns_of("operator"), [[1, 0], [0, 1], [0, 0]])  # missing → zeros
    rec = json.loads(json.dumps(enc.to_dict()))
    assert rec["format"] == "hier-intent-context-encoder" and rec["version"] == 1
    back = ContextEncoder.from_dict(rec)
    g = back.transform(_training(), per="flight")
    np.testing.assert_array_equal(g.X, f.X)
    assert g.feature_names == f.feature_names and g.groups == f.groups
    per_report = enc.transform(_training(), per="report")
    assert per_report.X.shape[0] == 4 and list(per_report.index) == [0, 1, 2, 3]
    assert enc.get_params()["standardize"] is True
    with pytest.raises(ValueError, match="version"):
        ContextEncoder.from_dict({**rec, "version": 99})


def test_unknown_category_is_all_zeros():
    enc = ContextEncoder(["operator", "runway"]).fit(_training(), "KBTP")
    new = _training().assign(operator=["airline"] * 4, runway=["17"] * 4)
    f = enc.transform(new, per="report")
    np.testing.assert_array_equal(f.X, 0.0)


def test_one_line_errors():
    r = _training()
    with pytest.raises(ValueError, match="context group 'wind' needs columns 'wind_east_mps'") as e:
        context_features(r.drop(columns=["wind_east_mps"]), "KBTP", "wind")
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="'runway' needs column 'runway' or the wind"):
        context_features(r.drop(columns=["wind_east_mps"]), "KBTP", "runway")
    with pytest.raises(ValueError, match="context column 'fuel' is not in the reports"):
        context_features(r, "KBTP", "fuel")
    trajair_like = r.assign(t=np.arange(4.0))  # seconds from an arbitrary origin, as in TrajAir
    for g in ("time_of_day", "day_of_week", "season"):
        with pytest.raises(ValueError, match="the source has no absolute time") as e:
            context_features(trajair_like, "KBTP", g)
        assert "\n" not in str(e.value) and g in str(e.value)
    context_features(trajair_like, "KBTP", "wind,runway")  # no time group: fine
    with pytest.raises(ValueError, match="not fitted"):
        ContextEncoder("wind").transform(r)
    with pytest.raises(ValueError, match="per must be"):
        context_features(r, "KBTP", "wind", per="day")
    with pytest.raises(ValueError, match="missing or non-finite"):
        ContextEncoder("mass_kg").fit(r, "KBTP").transform(r.assign(mass_kg=np.nan))


def test_float_seconds_with_an_epoch_are_absolute():
    """The OpenSky reader's float POSIX seconds carry ``attrs["t0_utc"]``."""
    r = _training()
    posix = r.assign(t=(r["t"] - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1))
    posix.attrs["t0_utc"] = "1970-01-01T00:00:00Z"
    pd.testing.assert_series_equal(utc_times(posix), r["t"].dt.tz_convert("UTC"), check_names=False)
    a = context_features(r, "KBTP", "time_of_day,day_of_week")
    b = context_features(posix, "KBTP", "time_of_day,day_of_week")
    np.testing.assert_allclose(a.X, b.X, atol=1e-9)
    with pytest.raises(ValueError, match="without a time zone"):
        utc_times(r.assign(t=r["t"].dt.tz_localize(None)))


def test_airport_time_zones_are_checked():
    from hier_intent.airports import register_airport

    assert load_airport("KBTP").timezone == "America/New_York"
    assert load_airport("YJLC").timezone == "Australia/Brisbane"
    entry = {"reference": {"lat_deg": 0.0, "lon_deg": 0.0, "elevation_ft": 0.0}, "pattern_altitude_agl_ft": 1000.0,
             "pattern_offset_nm": 0.75, "airspace": {"radius_nm": 5.0, "ceiling_ft": 6000.0}, "timezone": "Mars/Olympus",
             "runways": [{"name": "09/27", "ends": [
                 {"name": "09", "east_m": -500.0, "north_m": 0.0, "pattern_side": "left"},
                 {"name": "27", "east_m": 500.0, "north_m": 0.0, "pattern_side": "left"}]}]}
    with pytest.raises(ValueError, match="unknown time zone 'Mars/Olympus'"):
        register_airport("ZZTZ", entry)


def test_readers_keep_absolute_time(tmp_path):
    """OpenSky: float POSIX t with attrs["t0_utc"]; the epoch survives write_reports / read_reports;
    a parquet file's timezone-aware t is read as float POSIX seconds with the epoch."""
    from hier_intent.io import T0_POSIX, read_opensky, read_reports, write_reports

    ap = load_airport("KBTP")
    lat, lon, _ = ap.frame.to_geodetic(-3000.0 + 50.0 * np.arange(30), np.full(30, 1000.0))
    src = pd.DataFrame({"icao24": "A1B2C3", "timestamp": 1.7815e9 + np.arange(30.0), "latitude": lat,
                        "longitude": lon, "altitude": 2248.0, "groundspeed": 97.2, "track": 90.0})
    df = read_opensky(src, ap)
    assert pd.api.types.is_float_dtype(df["t"]) and df.attrs["t0_utc"] == T0_POSIX
    assert utc_times(df).iloc[0] == pd.Timestamp(1.7815e9, unit="s", tz="UTC")
    write_reports(df, tmp_path / "os.parquet")
    back = read_reports(tmp_path / "os.parquet")
    np.testing.assert_array_equal(utc_times(back), utc_times(df))
    aware = df.assign(t=utc_times(df))
    aware.attrs = {"airport": "KBTP"}
    write_reports(aware, tmp_path / "aware.parquet")
    assert pd.read_parquet(tmp_path / "aware.parquet")["t"].dt.tz is not None  # the file keeps timestamps
    r = read_reports(tmp_path / "aware.parquet")  # read as float POSIX seconds with the epoch
    assert pd.api.types.is_float_dtype(r["t"]) and r.attrs["t0_utc"] == T0_POSIX
    np.testing.assert_array_equal(r["t"], df["t"])
    np.testing.assert_allclose(context_features(r, ap, "time_of_day").X,
                               context_features(df, ap, "time_of_day").X, atol=1e-9)
