"""TrajAir (KBTP, CC BY 4.0, Patrikar et al. ICRA 2022): reader, frames, altitude datum, patterns.

The fixture tests run always (``tests/data/trajair_fixture``, a few real files). Tests marked
``trajair`` read the full ``7days1`` split from ``<repo>/../shared/data/trajair`` and are skipped
when it is absent.
"""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.io import DataValidationError, read_trajair, tracks_from_reports, trajair_day_index
from hier_intent.plotting import plot_flights
from hier_intent.units import FT, m_to_ft

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "data" / "trajair_fixture"
TRAJAIR = (REPO / ".." / "shared" / "data" / "trajair").resolve()
SEVEN_DAYS = TRAJAIR / "7days1"
needs_trajair = pytest.mark.skipif(not SEVEN_DAYS.is_dir(), reason=f"TrajAir not found at {SEVEN_DAYS}")


@pytest.fixture(scope="module")
def kbtp():
    return load_airport("KBTP")


@pytest.fixture(scope="module")
def fixture_reports():
    return read_trajair(FIXTURE)


# ---------------------------------------------------------------- fixture (always runs)

def test_fixture_segments_join_into_tracks(fixture_reports):
    df = fixture_reports
    sizes = df.groupby("flight_id").size().to_dict()
    # 10-a0b7f4: three contiguous 240-s segment files joined into one 720-s track
    assert sizes["10-a0b7f4"] == 720
    g = df[df.flight_id == "10-a0b7f4"]
    assert np.all(np.diff(g["t"].to_numpy()) == 1.0) and g["t"].iloc[0] == 7388.0
    # 10-a1279f (seven files) has a 55 s hole in its frames: split into two tracks
    assert {"10-a1279f", "10-a1279f#1", "10-a08937", "24-a982ca"} <= set(sizes)
    rep = df.attrs["validation"]
    assert rep.rows("gap") == 1
    # surface reports with z = 0 ("no altitude") are dropped and recorded, not silently lost
    assert rep.rows("nan_value") == 84
    assert rep.n_rows_in == 2754 and rep.n_rows_out == len(df)
    assert set(df["split"]) == {"train", "test"} and df.attrs["airport"] == "KBTP"
    tracks = tracks_from_reports(df)
    assert len(tracks) == df["flight_id"].nunique()
    assert all(np.all(np.isnan(tr.v_east)) for tr in tracks)  # TrajAir has no velocity
    assert all("wind_east_mps" in tr.extra for tr in tracks)


def _write_trajair(d: Path, rows, name="7_0_0_fled.txt"):
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_text("\n".join(" ".join(f"{v}" for v in r) for r in rows) + "\n")


def test_runway_axes_map_to_enu(tmp_path, kbtp):
    e08, e26 = kbtp.runway_end("08"), kbtp.runway_end("26")
    L = np.linalg.norm(e26.threshold - e08.threshold) / 1000.0
    rows = [(100 + i, 10561439, x, y, 0.5, -2.0, 1.0)
            for i, (x, y) in enumerate([(0.0, 0.0), (L, 0.0), (L / 2, 0.5), (L / 2, -0.5)])]
    _write_trajair(tmp_path / "d", rows)
    df = read_trajair(tmp_path / "d", altitude_datum="pressure", validate=False)
    p = df[["east_m", "north_m"]].to_numpy()
    assert p[0] == pytest.approx(e08.threshold, abs=1e-6)
    assert p[1] == pytest.approx(e26.threshold, abs=1e-6)
    mid = 0.5 * (e08.threshold + e26.threshold)
    left = np.array([-e08.direction[1], e08.direction[0]])  # 90° counter-clockwise of the 08 heading
    assert p[2] == pytest.approx(mid + 500.0 * left, abs=1e-6)
    assert p[3] == pytest.approx(mid - 500.0 * left, abs=1e-6)
    assert left[1] > 0.9  # left of runway 08 (heading 072°) is north-north-west
    # altitude: pressure datum = z minus the field elevation
    assert df["alt_m"].to_numpy() == pytest.approx(500.0 - 1248.0 * FT)
    # wind in runway axes → ENU, magnitude kept; wind_x < 0 (air moving toward −x) → land on 08
    w = df[["wind_east_mps", "wind_north_mps"]].to_numpy()[0]
    assert np.hypot(*w) == pytest.approx(np.hypot(2.0, 1.0))
    assert w @ e08.direction == pytest.approx(-2.0) and w @ left == pytest.approx(1.0)
    assert kbtp.runway_for_wind(*w).name == "08"
    assert df["flight_id"].iloc[0] == "7-a1279f" and df["icao24"].iloc[0] == "a1279f"


def test_ground_datum_puts_taxiing_aircraft_at_zero(fixture_reports):
    df = fixture_reports
    # 10-a1279f taxis from the apron to runway 26 and takes off: its first reports are on the ground
    g = df[df.flight_id == "10-a1279f"]
    step = np.hypot(np.diff(g["east_m"]), np.diff(g["north_m"]))
    slow = np.r_[step < 8.0, False] & (g["t"].to_numpy() < 7280)
    assert slow.sum() > 50
    assert abs(np.median(g["alt_m"].to_numpy()[slow])) < 10.0  # ground datum: ~0 m above field
    # the raw z is the uncorrected pressure altitude: 1,100 ft here, 148 ft below the field
    assert np.median(m_to_ft(g["pressure_alt_m"].to_numpy()[slow])) == pytest.approx(1100.0, abs=30.0)
    p = read_trajair(FIXTURE, altitude_datum="pressure")
    gp = p[(p.flight_id == "10-a1279f") & p["t"].isin(g["t"].to_numpy()[slow])]
    assert len(gp) == slow.sum()
    assert np.median(gp["alt_m"]) == pytest.approx((1100.0 - 1248.0) * FT, abs=10.0)


def test_bad_trajair_input_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_trajair(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataValidationError, match="no TrajAir"):
        read_trajair(tmp_path / "empty")
    _write_trajair(tmp_path / "cols", [(1, 10561439, 0.1, 0.2, 0.5)])
    with pytest.raises(DataValidationError, match="columns"):
        read_trajair(tmp_path / "cols")
    _write_trajair(tmp_path / "name", [(1, 10561439, 0.1, 0.2, 0.5, 0, 0)], name="scene.txt")
    with pytest.raises(DataValidationError, match="scene number"):
        read_trajair(tmp_path / "name")
    _write_trajair(tmp_path / "id", [(1, 1.5, 0.1, 0.2, 0.5, 0, 0)])
    with pytest.raises(DataValidationError, match="ICAO"):
        read_trajair(tmp_path / "id")
    with pytest.raises(ValueError, match="altitude_datum"):
        read_trajair(FIXTURE, altitude_datum="msl")


def test_day_index_follows_frame_restarts():
    scene = np.array([1, 1, 2, 3, 3, 4])
    frame = np.array([0, 50, 60, 100, 200, 10])
    assert trajair_day_index(scene, frame) == {1: 0, 2: 0, 3: 0, 4: 1}


def test_plot_fixture_tracks(tmp_path, fixture_reports, kbtp):
    fig = plot_flights(fixture_reports, kbtp, path=tmp_path / "kbtp.png", max_flights=5)
    assert len(fig.axes) == 2
    assert (tmp_path / "kbtp.png").stat().st_size > 20_000


# ---------------------------------------------------------------- full 7days1 (marked trajair)

def pattern_side_evidence(tracks, airport):
    """Count downwind-leg reports left / right of the landing direction, per runway in use.

    Runway in use for a track: the direction of its fast (> 20 m/s), low (< 100 m) reports over
    the runway (|y| < 100 m, x within 1 km of the runway ends): landings and take-offs both go
    into the wind. Downwind reports: 150–450 m above the field, 0.4–2.5 km from the centreline,
    abeam the runway ±1.5 km, speed > 25 m/s, track within ~32° of the reciprocal of the landing
    direction. Returns a DataFrame (one row per track with a runway) and the report counts.
    """
    e08, e26 = airport.runway_end("08"), airport.runway_end("26")
    u, L = e08.direction, e08.length
    left = np.array([-u[1], u[0]])
    rows = []
    for tr in tracks:
        if len(tr) < 30:
            continue
        p = tr.position[:, :2] - e08.threshold
        x, y = p @ u, p @ left
        k = 5  # velocity: central differences over 10 s
        vx, vy = np.full(len(tr), np.nan), np.full(len(tr), np.nan)
        dt = tr.t[2 * k:] - tr.t[:-2 * k]
        vx[k:-k], vy[k:-k] = (x[2 * k:] - x[:-2 * k]) / dt, (y[2 * k:] - y[:-2 * k]) / dt
        sp = np.hypot(vx, vy)
        with np.errstate(invalid="ignore"):
            rw = (tr.alt < 100) & (np.abs(y) < 100) & (x > -1000) & (x < L + 1000) & (sp > 20)
            if rw.sum() < 5:
                continue
            d = np.sign(np.sum(np.sign(vx[rw])))  # +1: runway 08 in use, −1: runway 26
            if d == 0:
                continue
            dw = ((tr.alt > 150) & (tr.alt < 450) & (np.abs(y) > 400) & (np.abs(y) < 2500)
                  & (x > -1500) & (x < L + 1500) & (sp > 25) & (vx * d < -0.85 * sp))
        wind_x = float(np.median(tr.extra["wind_east_mps"] * u[0] + tr.extra["wind_north_mps"] * u[1]))
        rows.append({"flight_id": tr.flight_id, "runway": "08" if d > 0 else "26", "wind_x": wind_x,
                     "left": int(np.sum(dw & (y * d > 0))), "right": int(np.sum(dw & (y * d < 0))),
                     "offset_m": float(np.median(np.abs(y[dw]))) if dw.any() else np.nan})
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def seven_days():
    return read_trajair(SEVEN_DAYS)


@pytest.mark.trajair
@needs_trajair
def test_7days1_loads_into_tracks(seven_days, record_property):
    df = seven_days
    rep = df.attrs["validation"]
    tracks = tracks_from_reports(df)
    hours = len(df) / 3600.0  # 1 Hz reports
    n_files = len(list(SEVEN_DAYS.glob("train/*.txt"))) + len(list(SEVEN_DAYS.glob("test/*.txt")))
    record_property("trajair_files", n_files)
    record_property("trajair_flights", len(tracks))
    record_property("trajair_hours", round(hours, 2))
    print(f"\nTrajAir 7days1: {n_files} files, {rep.n_rows_in} rows, {rep.n_flights_in} (scene, aircraft) "
          f"tracks → {len(tracks)} flights, {hours:.1f} h\n{rep.summary()}")
    assert n_files == 1447
    assert 900 <= len(tracks) <= 1100 and 95.0 <= hours <= 100.0
    assert set(df["split"]) == {"train", "test"}
    assert len(set(trajair_day_index(df["scene"].to_numpy(), df["t"].to_numpy()).values())) == 7
    # nothing lost silently: every dropped row is accounted for in the report
    dropped = sum(i.n_rows for i in rep.issues if i.action == "dropped_rows")
    assert rep.n_rows_in - rep.n_rows_out == dropped
    assert rep.rows("nan_value") > 0 and rep.has("gap")
    durations = np.array([tr.duration for tr in tracks])
    assert durations.max() > 30 * 60  # joined segment files: tracks of tens of minutes


@pytest.mark.trajair
@needs_trajair
def test_7days1_altitude_is_uncorrected_pressure_altitude(seven_days, kbtp):
    """z is the barometric (29.92 inHg) altitude: on the ground it sits below the field elevation
    by a day-dependent amount (QNH), so the ground datum removes it per scene."""
    df = seven_days
    field_ft = m_to_ft(df.groupby("scene")["field_pressure_alt_m"].first().to_numpy())
    day = df.groupby("scene")["scene"].first().map(trajair_day_index(df["scene"].to_numpy(), df["t"].to_numpy()))
    by_day = pd.Series(field_ft, index=day.to_numpy()).groupby(level=0).median()
    print(f"\nfield pressure altitude by day (ft): {by_day.round().to_dict()}")
    assert np.all(by_day < 1248.0) and np.all(by_day > 500.0)  # QNH above 29.92 inHg on all seven days
    assert by_day.max() - by_day.min() >= 300.0  # varies with the weather: not a fixed offset
    # aircraft rolling on the runway (fast, on the centreline between the thresholds) are at ~0 ft
    tr = tracks_from_reports(df)
    alts = []
    e08 = kbtp.runway_end("08")
    left = np.array([-e08.direction[1], e08.direction[0]])
    for t in tr:
        p = t.position[:, :2] - e08.threshold
        x, y = p @ e08.direction, p @ left
        sp = np.r_[np.hypot(np.diff(t.east), np.diff(t.north)), np.nan]
        on_rwy = (x > 100) & (x < e08.length - 100) & (np.abs(y) < 30) & (sp > 10) & (sp < 25)
        alts.append(t.alt[on_rwy])
    alts = np.concatenate(alts)
    print(f"rolling on the runway: {len(alts)} reports, median {np.median(alts) / FT:.0f} ft above the field")
    assert len(alts) > 1000 and abs(np.median(alts)) < 15.0


@pytest.mark.trajair
@needs_trajair
def test_7days1_pattern_sides(seven_days, kbtp):
    """Downwind legs of both runways lie left of the landing direction: standard left traffic."""
    ev = pattern_side_evidence(tracks_from_reports(seven_days), kbtp)
    tot = ev.groupby("runway")[["left", "right"]].sum()
    ev["side"] = np.where(ev.left + ev.right < 20, "none", np.where(ev.left > ev.right, "left", "right"))
    per_track = pd.crosstab(ev.runway, ev.side)
    windy = ev[ev.wind_x.abs() > 0.5]
    into_wind = np.mean((windy.runway == "08") == (windy.wind_x < 0))
    print(f"\ndownwind reports by runway:\n{tot}\ntracks by pattern side:\n{per_track}\n"
          f"runway into the wind in {into_wind:.1%} of {len(windy)} windy tracks; median downwind "
          f"offset {ev.offset_m.median():.0f} m")
    for rwy in ("08", "26"):
        frac_left = tot.loc[rwy, "left"] / tot.loc[rwy].sum()
        assert tot.loc[rwy].sum() > 5000 and frac_left > 0.9, rwy
        assert per_track.loc[rwy, "left"] > 10 * per_track.loc[rwy].get("right", 0), rwy
        assert kbtp.runway_end(rwy).pattern_side == "left"
    assert into_wind > 0.85
