"""Write the live-format fixtures of this directory from the TrajAir fixture (run from the repository root).

    python tests/data/live/make_fixtures.py

Two aircraft of ``tests/data/trajair_fixture`` (a08937 and a0b7f4, KBTP), 40 one-second reports
each from 2026-12-20 12:00:00 UTC, with ground velocity from centred differences of the
positions, written in each receiver format by the project's own encoders:

* ``kbtp.sbs`` — SBS-1 BaseStation lines as readsb serves them on port 30003 (``MSG,4`` velocity
  then ``MSG,3`` position per report), plus one ``MSG,1`` callsign line, one ``MSG,8`` line and one
  line of another feed (``STA``), which readers skip;
* ``kbtp.beast`` — Mode-S Beast binary (DF17 type codes 19 and 11, 12-MHz MLAT counter from
  12:00:00);
* ``kbtp.avr`` — the same messages as AVR lines with MLAT counters (``@…;``);
* ``aircraft/aircraft_<k>.json`` — three readsb ``aircraft.json`` snapshots 10 s apart;
* ``trace_full_a08937.json`` — a readsb trace file of the first aircraft;
* ``opensky_states.csv`` — OpenSky historical state vectors (``state_vectors_data4`` columns,
  SI units) of both aircraft.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from hier_intent.airports import load_airport
from hier_intent.io import read_trajair
from hier_intent.sources import (BEAST_HZ, Observation, adsb_position, adsb_velocity, avr_line, beast_frame,
                                 sbs_line)
from hier_intent.units import fpm_to_mps, ft_to_m, heading_from_velocity, kt_to_mps, m_to_ft, mps_to_fpm, mps_to_kt, rad_to_deg, utc_seconds

HERE = Path(__file__).parent
ROOT = HERE.parents[2]
START = float(utc_seconds("2026-12-20T12:00:00Z")[0])
FLIGHTS = ("10-a08937", "10-a0b7f4")
N = 40


def fixture_reports() -> pd.DataFrame:
    """The 2 × 40 reports with velocity (centred differences), times from :data:`START`."""
    r = read_trajair(ROOT / "tests" / "data" / "trajair_fixture")
    parts = []
    for f in FLIGHTS:
        g = r[r["flight_id"] == f].iloc[:N].copy()
        for c, v in (("east_m", "v_east_mps"), ("north_m", "v_north_mps"), ("alt_m", "v_up_mps")):
            g[v] = np.gradient(g[c].to_numpy(), g["t"].to_numpy())
        g["t"] = START + np.arange(N, dtype=float) + (0.5 if f == FLIGHTS[1] else 0.0)
        parts.append(g)
    return pd.concat(parts, ignore_index=True).sort_values("t", kind="stable").reset_index(drop=True)


def observations(rep: pd.DataFrame) -> list[Observation]:
    ap = load_airport("KBTP")
    lat, lon, _ = ap.frame.to_geodetic(rep["east_m"].to_numpy(), rep["north_m"].to_numpy())
    alt = m_to_ft(rep["alt_m"].to_numpy() + ap.elevation_m)
    ve, vn = rep["v_east_mps"].to_numpy(), rep["v_north_mps"].to_numpy()
    gs, trk = mps_to_kt(np.hypot(ve, vn)), rad_to_deg(heading_from_velocity(ve, vn))
    vr = mps_to_fpm(rep["v_up_mps"].to_numpy())
    return [Observation(str(rep["icao24"].iloc[i]), float(rep["t"].iloc[i]), float(lat[i]), float(lon[i]),
                        float(alt[i]), float(gs[i]), float(trk[i]), float(vr[i])) for i in range(len(rep))]


def main() -> None:
    rep = fixture_reports()
    obs = observations(rep)
    sbs = ["STA,,1,1,A08937,1,2026/12/20,11:59:59.000,2026/12/20,11:59:59.000,RM\n",
           sbs_line(Observation("a08937", START - 0.5, callsign="N421CS"), 1),
           "MSG,8,1,1,A08937,1,2026/12/20,11:59:59.600,2026/12/20,11:59:59.600,,,,,,,,,,,,0\n"]
    beast, avr = [], []
    odd: dict[str, bool] = {}
    for o in obs:
        sbs += [sbs_line(o, 4), sbs_line(o, 3)]
        ticks = int(round((o.t - START) * BEAST_HZ))
        k = odd[o.icao24] = not odd.get(o.icao24, True)
        for msg in (adsb_velocity(o.icao24, o.gs_kt, o.track_deg, o.vr_fpm),
                    adsb_position(o.icao24, o.lat, o.lon, o.alt_ft, k)):
            beast.append(beast_frame(msg, ticks))
            avr.append(avr_line(msg, ticks))
    (HERE / "kbtp.sbs").write_text("".join(sbs))
    (HERE / "kbtp.beast").write_bytes(b"".join(beast))
    (HERE / "kbtp.avr").write_text("".join(avr))
    snaps = HERE / "aircraft"
    snaps.mkdir(exist_ok=True)
    for k, now in enumerate((START + 10.2, START + 20.2, START + 30.2)):
        seen = [o for o in obs if o.t <= now]
        last = {o.icao24: o for o in seen}
        ac = [{"hex": o.icao24, "type": "adsb_icao", "flight": "N421CS  " if o.icao24 == "a08937" else None,
               "alt_baro": round(o.alt_ft), "gs": round(o.gs_kt, 1), "track": round(o.track_deg, 2),
               "baro_rate": int(round(o.vr_fpm / 64.0) * 64), "lat": round(o.lat, 6), "lon": round(o.lon, 6),
               "nic": 8, "seen_pos": round(now - o.t, 1), "seen": round(now - o.t, 1), "messages": 2 * len(seen),
               "rssi": -12.5} for o in last.values()]
        for a in ac:
            if a["flight"] is None:
                del a["flight"]
        snap = {"now": now, "messages": 2 * len(seen), "aircraft": ac + [{"hex": "~2d0001", "type": "tisb_other",
                                                                           "seen": 12.0, "messages": 3}]}
        (snaps / f"aircraft_{k}.json").write_text(json.dumps(snap, indent=1) + "\n")
    first = [o for o in obs if o.icao24 == "a08937"]
    t0 = first[0].t
    trace = {"icao": "a08937", "r": "N421CS", "t": "C172", "timestamp": t0,
             "trace": [[round(o.t - t0, 2), round(o.lat, 6), round(o.lon, 6), round(o.alt_ft), round(o.gs_kt, 1),
                        round(o.track_deg, 1), 0, int(round(o.vr_fpm)), None, "adsb_icao", None, None, None, None]
                       for o in first]}
    trace["trace"][5][6] = 1  # a stale point (flags bit 0), which readers skip
    (HERE / "trace_full_a08937.json").write_text(json.dumps(trace) + "\n")
    ap = load_airport("KBTP")
    sv = pd.DataFrame({"time": [int(o.t) for o in obs], "icao24": [o.icao24 for o in obs],
                       "lat": [o.lat for o in obs], "lon": [o.lon for o in obs],
                       "velocity": kt_to_mps([o.gs_kt for o in obs]),
                       "heading": [o.track_deg for o in obs], "vertrate": fpm_to_mps([o.vr_fpm for o in obs]),
                       "callsign": ["N421CS  " if o.icao24 == "a08937" else "" for o in obs],
                       "onground": False, "alert": False, "spi": False, "squawk": "1200",
                       "baroaltitude": ft_to_m([o.alt_ft for o in obs]),
                       "geoaltitude": ft_to_m([o.alt_ft for o in obs]) + 45.0,
                       "lastposupdate": [o.t for o in obs], "lastcontact": [o.t for o in obs],
                       "serials": "[1433801924]", "hour": int(START // 3600 * 3600)})
    sv.to_csv(HERE / "opensky_states.csv", index=False)
    print(f"wrote {len(obs)} reports of {len(FLIGHTS)} aircraft at {ap.name} to {HERE}")


if __name__ == "__main__":
    main()
