"""ADS-B as receivers serve it: SBS-1 BaseStation text, readsb JSON, raw Mode S (Beast, AVR).

Readers (each takes explicit units and time conventions; every one returns the canonical
reports table of :mod:`hier_intent.io`, docs/interfaces.md "Data"):

=========================== ================================================================
reader                      input
=========================== ================================================================
:func:`read_sbs`            SBS-1 BaseStation text (dump1090 / readsb port 30003): ``MSG,…``
                            lines, altitude ft, ground speed kt, track deg, vertical rate
                            ft/min, date and time of the message (receiver clock:
                            ``utc_offset_s``)
:func:`read_aircraft_json`  readsb / dump1090 ``aircraft.json`` snapshots (``now`` s,
                            ``seen_pos`` s ago, ``alt_baro`` ft or ``"ground"``, ``gs`` kt,
                            ``track`` deg, ``baro_rate`` ft/min)
:func:`read_trace_json`     readsb trace files (``trace_full_<hex>.json``, gzip or not:
                            ``timestamp`` + per-point offsets, ft, kt, deg, ft/min)
:func:`read_beast`          Mode-S Beast binary (port 30005), decoded with ``pyModeS``
:func:`read_avr`            AVR hex lines (``*…;`` or ``@<12 hex MLAT>…;``, port 30002),
                            decoded with ``pyModeS``
=========================== ================================================================

Raw Mode S is decoded by ``pyModeS`` (:class:`ModeSDecoder`): every DF17/18 message on its own,
airborne and surface positions resolved against the airport's reference point (locally
unambiguous within 180 NM airborne, 45 NM surface), so decoding depends on no message order.
No CPR decoding is written here. The encoders (:func:`adsb_position`, :func:`adsb_velocity`,
:func:`beast_frame`, :func:`sbs_line`) exist for ``hier-intent replay`` and the tests: they
write DF17 extended squitters (the CPR *encoding* of ICAO Doc 9871 §C.2.6, CRC from
``pyModeS``) that ``pyModeS`` decodes back.

From messages to reports: :class:`ReportAssembler` is the one path (files and the live
service alike). A report is a position message with the aircraft's altitude (the message's,
else its last altitude message within ``altitude_max_age_s``) and velocity (its last velocity
message within ``velocity_max_age_s``, else NaN). It holds reports for ``reorder_s`` of feed time
(the latest message time seen) and releases them in time order; a report not later than the
aircraft's last released one is dropped (``duplicate`` if it repeats that time, else ``late``).
A report more than ``new_track_after_s`` after the aircraft's previous one starts a new track:
flight id ``"<icao24>#k"`` (the separator of :func:`hier_intent.io.validate_reports`).
Reports on the ground or without altitude are dropped (counted).
"""

from __future__ import annotations

import calendar
import gzip
import heapq
import json
import math
import os
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np
import pandas as pd

from .airports import Airport, load_airport
from .io import DataValidationError, geodetic_report_columns, validate_reports
from .units import deg_to_rad, fpm_to_mps, ft_to_m, kt_to_mps, utc_iso

__all__ = [
    "names_the_file",
    "Observation", "ReportAssembler", "parse_sbs_line", "sbs_line", "read_sbs",
    "aircraft_json_observations", "read_aircraft_json", "trace_observations", "read_trace_json",
    "ModeSDecoder", "beast_frames", "beast_frame", "avr_messages", "avr_line", "read_beast", "read_avr",
    "adsb_position", "adsb_velocity", "BEAST_HZ", "reports_table", "report_columns",
]

PathArg = Union[str, "os.PathLike[str]"]

#: Beast MLAT counter rate of dump1090 / readsb (ticks per second).
BEAST_HZ = 12_000_000.0
_BEAST_ESC = 0x1A
_BEAST_LEN = {0x31: 2, 0x32: 7, 0x33: 14, 0x34: 0}  # payload bytes per frame type (0x34: status, no payload)
_NAN = float("nan")


@dataclass(slots=True)
class Observation:
    """What one message says about one aircraft (units as received: ft, kt, deg, ft/min).

    Attributes
    ----------
    icao24 : str
        Lower-case hex address.
    t : float
        Message time, POSIX s.
    lat, lon : float, deg (NaN: no position)
    alt_ft : float, ft (barometric, MSL; NaN: none)
    gs_kt, track_deg, vr_fpm : float (NaN: no velocity)
    callsign : str or None
    on_ground : bool
    received : float
        When the bytes of the message were read (``time.perf_counter`` s; NaN: not live).
    """

    icao24: str
    t: float
    lat: float = _NAN
    lon: float = _NAN
    alt_ft: float = _NAN
    gs_kt: float = _NAN
    track_deg: float = _NAN
    vr_fpm: float = _NAN
    callsign: str | None = None
    on_ground: bool = False
    received: float = _NAN


@dataclass(slots=True)
class _Aircraft:
    last_t: float = -math.inf  # last released report
    segment: int = -1
    alt: tuple = (-math.inf, _NAN)  # (t, ft)
    vel: tuple = (-math.inf, _NAN, _NAN, _NAN)  # (t, kt, deg, ft/min)
    callsign: str | None = None


@dataclass
class ReportAssembler:
    """Messages → reports, in time order per aircraft (module docstring).

    Parameters
    ----------
    airport : Airport or str
    reorder_s : float, s of feed time
        Hold reports this long to put late messages back in order (0: release at once).
    velocity_max_age_s, altitude_max_age_s : float, s
        Oldest velocity / altitude message joined to a position.
    new_track_after_s : float, s
        Silence after which an aircraft's next report starts a new track.

    Attributes
    ----------
    counts : Counter
        ``messages``, ``reports``, ``duplicate``, ``late``, ``no_altitude``, ``on_ground``,
        ``new_track``.
    clock : float
        Feed time: the latest message time seen (POSIX s).
    """

    airport: Airport | str
    reorder_s: float = 0.0
    velocity_max_age_s: float = 2.0
    altitude_max_age_s: float = 10.0
    new_track_after_s: float = 60.0
    counts: Counter = field(default_factory=Counter)
    clock: float = -math.inf

    def __post_init__(self):
        if isinstance(self.airport, str):
            self.airport = load_airport(self.airport)
        if self.reorder_s < 0:
            raise ValueError(f"reorder_s must be ≥ 0, got {self.reorder_s}")
        self._ac: dict[str, _Aircraft] = {}
        self._heap: list = []
        self._seq = 0

    def add(self, obs: Observation) -> None:
        """Take one message: altitude and velocity are remembered, a position becomes a pending report."""
        self.counts["messages"] += 1
        ac = self._ac.get(obs.icao24)
        if ac is None:
            ac = self._ac[obs.icao24] = _Aircraft()
        t = obs.t
        if t > self.clock:
            self.clock = t
        if obs.callsign:
            ac.callsign = obs.callsign
        if obs.alt_ft == obs.alt_ft and t >= ac.alt[0]:
            ac.alt = (t, obs.alt_ft)
        if obs.gs_kt == obs.gs_kt and obs.track_deg == obs.track_deg and t >= ac.vel[0]:
            ac.vel = (t, obs.gs_kt, obs.track_deg, obs.vr_fpm)
        if obs.lat != obs.lat or obs.lon != obs.lon:
            return
        if obs.on_ground:
            self.counts["on_ground"] += 1
            return
        alt = obs.alt_ft
        if alt != alt:
            alt = ac.alt[1] if t - ac.alt[0] <= self.altitude_max_age_s and ac.alt[0] <= t else _NAN
        if alt != alt:
            self.counts["no_altitude"] += 1
            return
        v = ac.vel if abs(t - ac.vel[0]) <= self.velocity_max_age_s else (0.0, _NAN, _NAN, _NAN)
        self._seq += 1
        heapq.heappush(self._heap, (t, self._seq, obs.icao24, obs.lat, obs.lon, alt, v[1], v[2], v[3], obs.received))

    def release(self, flush: bool = False) -> list[tuple]:
        """Pending reports whose time is ≤ feed time − ``reorder_s`` (all with ``flush``), in time order.

        Returns
        -------
        list of (flight_id, icao24, t, lat, lon, alt_ft, gs_kt, track_deg, vr_fpm, new_track, callsign, received)
            ``new_track``: the report starts a new track of its aircraft; ``received``: when its
            position message was read (:attr:`Observation.received`).
        """
        out = []
        horizon = math.inf if flush else self.clock - self.reorder_s
        heap = self._heap
        while heap and heap[0][0] <= horizon:
            t, _, icao, lat, lon, alt, gs, trk, vr, rcv = heapq.heappop(heap)
            ac = self._ac[icao]
            if t <= ac.last_t:
                self.counts["duplicate" if t == ac.last_t else "late"] += 1
                continue
            new = t - ac.last_t > self.new_track_after_s
            if new:
                ac.segment += 1
                self.counts["new_track"] += 1
            ac.last_t = t
            self.counts["reports"] += 1
            fid = icao if ac.segment == 0 else f"{icao}#{ac.segment}"
            out.append((fid, icao, t, lat, lon, alt, gs, trk, vr, new, ac.callsign, rcv))
        return out

    def last_time(self, icao24: str) -> float:
        """Time of the aircraft's last released report (−inf: none)."""
        ac = self._ac.get(icao24)
        return -math.inf if ac is None else ac.last_t


def report_columns(released: Sequence[tuple], airport: Airport) -> dict[str, np.ndarray]:
    """Released reports (:meth:`ReportAssembler.release`) → canonical report columns (SI, ENU) as
    arrays, with ``icao24``, ``v_up_mps``, ``callsign``, ``new_track`` and ``received``."""
    cols = list(zip(*released)) if released else [()] * 12
    fid, icao, t, lat, lon, alt, gs, trk, vr, new, cs, rcv = (np.asarray(c) for c in cols)
    out = geodetic_report_columns(fid.astype(object), t.astype(float), lat.astype(float), lon.astype(float),
                                  ft_to_m(alt.astype(float)), kt_to_mps(gs.astype(float)),
                                  deg_to_rad(trk.astype(float)), airport)
    out.update({"icao24": icao.astype(object), "v_up_mps": fpm_to_mps(vr.astype(float)),
                "callsign": cs.astype(object), "new_track": new.astype(bool), "received": rcv.astype(float)})
    return out


def reports_table(released: Sequence[tuple], airport: Airport) -> pd.DataFrame:
    """:func:`report_columns` as the canonical reports table (``received`` left out)."""
    cols = report_columns(released, airport)
    del cols["received"]
    return pd.DataFrame(cols)


def _assembled(observations: Iterable[Observation], airport: Airport | str, source: str, validate: bool,
               assembler_kw: dict, validate_kw: dict) -> pd.DataFrame:
    """Observations → reports through one :class:`ReportAssembler` (the path the live service takes)."""
    asm = ReportAssembler(airport, **assembler_kw)
    released = []
    for obs in observations:
        asm.add(obs)
        released += asm.release()
    released += asm.release(flush=True)
    out = reports_table(released, asm.airport)
    out.attrs.update({"airport": asm.airport.name, "source": source, "assembly": dict(asm.counts)})
    if validate:
        out, _ = validate_reports(out, **{"airport": asm.airport, **validate_kw})
    return out


# -------------------------------------------------------------------------------- SBS-1


def _f(text: str) -> float:
    return float(text) if text else _NAN


def parse_sbs_line(line: str, utc_offset_s: float = 0.0) -> Observation | None:
    """One SBS-1 BaseStation line → :class:`Observation` (None: not a ``MSG`` line).

    Fields (comma-separated, 22): ``MSG``, transmission type, session, aircraft, hex ident,
    flight, date and time generated (``YYYY/MM/DD``, ``HH:MM:SS.sss``), date and time logged,
    callsign, altitude ft, ground speed kt, track deg, lat, lon, vertical rate ft/min, squawk,
    alert, emergency, SPI, is-on-ground. The generated date and time is the message time, on the
    receiver's clock: UTC + ``utc_offset_s`` (dump1090 writes local time, readsb UTC).

    Raises
    ------
    ValueError
        A ``MSG`` line with too few fields or an unreadable time or number (the text quoted).
    """
    f = line.rstrip("\r\n").split(",")
    if f[0] != "MSG":
        return None
    if len(f) < 16:
        raise ValueError(f"SBS line has {len(f)} fields, expected 22: {line.strip()[:80]!r}")
    try:
        y, mo, d = f[6].split("/")
        hh, mm, ss = f[7].split(":")
        sec = float(ss)
        t = calendar.timegm((int(y), int(mo), int(d), int(hh), int(mm), 0)) + sec - utc_offset_s
        cs = f[10].strip() or None
        return Observation(f[4].strip().lower(), t, _f(f[14]), _f(f[15]), _f(f[11]), _f(f[12]), _f(f[13]),
                           _f(f[16]) if len(f) > 16 else _NAN, cs,
                           len(f) > 21 and f[21].strip() in ("-1", "1"))
    except ValueError:
        raise ValueError(f"unreadable SBS line: {line.strip()[:80]!r}") from None


def _num(v: float, fmt: str) -> str:
    return format(v, fmt) if v == v else ""


def sbs_line(obs: Observation, msg_type: int) -> str:
    """An SBS-1 ``MSG`` line (with newline) of an observation; readsb's layout (UTC times).

    ``msg_type`` 3: position (altitude, lat, lon to 6 decimals), 4: velocity (ground speed,
    track, vertical rate), 1: callsign."""
    stamp = utc_iso(obs.t)[0]  # YYYY-MM-DDTHH:MM:SS.sssZ
    date, time = stamp[:10].replace("-", "/"), stamp[11:23]
    alt = _num(obs.alt_ft, ".0f") if msg_type == 3 else ""
    pos = (_num(obs.lat, ".6f"), _num(obs.lon, ".6f")) if msg_type == 3 else ("", "")
    vel = (_num(obs.gs_kt, ".1f"), _num(obs.track_deg, ".1f"), _num(obs.vr_fpm, ".0f")) if msg_type == 4 else ("",) * 3
    cs = (obs.callsign or "") if msg_type == 1 else ""
    ground = "-1" if obs.on_ground else "0"
    return (f"MSG,{msg_type},1,1,{obs.icao24.upper()},1,{date},{time},{date},{time},{cs},{alt},{vel[0]},{vel[1]},"
            f"{pos[0]},{pos[1]},{vel[2]},,0,0,0,{ground}\n")


def _lines(source: PathArg | str | Iterable[str]) -> Iterable[str]:
    if isinstance(source, (str, os.PathLike)) and "\n" not in str(source) and Path(source).exists():
        return Path(source).read_text().splitlines()
    if isinstance(source, str):
        if "\n" not in source and not source.startswith("MSG"):
            raise FileNotFoundError(f"no such file: {source}")
        return source.splitlines()
    return source


def names_the_file(reader):
    """Decorate a file reader: malformed content (bad bytes, wrong JSON shape, short lines) is one
    :class:`~hier_intent.io.DataValidationError` that names the file, never another exception."""
    @functools.wraps(reader)
    def read(source, *args, **kwargs):
        try:
            return reader(source, *args, **kwargs)
        except DataValidationError:
            raise
        except (ValueError, TypeError, KeyError, IndexError, AttributeError, UnicodeDecodeError) as exc:
            named = isinstance(source, os.PathLike) or (isinstance(source, str) and "\n" not in source
                                                        and len(source) < 4096)
            where = source if named else "input"
            text = str(exc)
            prefix = "" if str(where) in text else f"{where}: "
            raise DataValidationError(f"{prefix}{text or type(exc).__name__}") from None
    return read


@names_the_file
def read_sbs(source: PathArg | str | Iterable[str], airport: Airport | str, *, utc_offset_s: float = 0.0,
             validate: bool = True, reorder_s: float = 0.0, velocity_max_age_s: float = 2.0,
             altitude_max_age_s: float = 10.0, new_track_after_s: float = 60.0,
             **validate_kwargs: Any) -> pd.DataFrame:
    """SBS-1 BaseStation text (a file, the text itself, or lines) → canonical reports table.

    Parameters
    ----------
    source : path-like, str or iterable of str
    airport : Airport or str
    utc_offset_s : float, s
        The receiver clock's offset from UTC (:func:`parse_sbs_line`).
    validate : bool
        :func:`hier_intent.io.validate_reports` (keywords passed on). ``False`` gives exactly the
        reports the live service (``hier-intent watch``) gives its tracker.
    reorder_s, velocity_max_age_s, altitude_max_age_s, new_track_after_s
        :class:`ReportAssembler`.

    Returns
    -------
    DataFrame
        Reports with extras ``icao24``, ``v_up_mps``, ``callsign``, ``new_track``; ``attrs``
        hold ``airport``, ``source`` (``"sbs"``) and ``assembly`` (the assembler's counts).
    """
    obs = (o for o in (parse_sbs_line(ln, utc_offset_s) for ln in _lines(source) if ln.strip()) if o is not None)
    kw = {"reorder_s": reorder_s, "velocity_max_age_s": velocity_max_age_s,
          "altitude_max_age_s": altitude_max_age_s, "new_track_after_s": new_track_after_s}
    return _assembled(obs, airport, "sbs", validate, kw, validate_kwargs)


# -------------------------------------------------------------------------------- readsb JSON


def _alt(v) -> tuple[float, bool]:
    """readsb altitude field → (ft, on ground)."""
    if v == "ground":
        return _NAN, True
    return (float(v), False) if isinstance(v, (int, float)) else (_NAN, False)


def _load_json(path: PathArg) -> Any:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such file: {p}")
    raw = p.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    try:
        return json.loads(raw)
    except ValueError as exc:
        raise ValueError(f"{p}: not JSON ({exc})") from None


def aircraft_json_observations(snapshot: dict) -> list[Observation]:
    """The aircraft of one ``aircraft.json`` snapshot (``now`` s; per aircraft ``hex``, ``lat``,
    ``lon``, ``seen_pos`` s before ``now``, ``alt_baro`` ft or ``"ground"``, ``gs`` kt, ``track``
    deg, ``baro_rate`` ft/min, ``flight``). Aircraft without a position give altitude and velocity
    only; MLAT / TIS-B entries are read like ADS-B ones."""
    if "now" not in snapshot or "aircraft" not in snapshot:
        raise ValueError("an aircraft.json snapshot has the keys 'now' and 'aircraft'")
    now = float(snapshot["now"])
    out = []
    for a in snapshot["aircraft"]:
        hexid = str(a.get("hex", "")).strip().lower().lstrip("~")
        if not hexid:
            continue
        alt, ground = _alt(a.get("alt_baro"))
        t = now - float(a.get("seen_pos", a.get("seen", 0.0)))
        has_pos = "lat" in a and "lon" in a
        out.append(Observation(hexid, t, float(a["lat"]) if has_pos else _NAN, float(a["lon"]) if has_pos else _NAN,
                               alt, float(a.get("gs", _NAN)), float(a.get("track", _NAN)),
                               float(a.get("baro_rate", _NAN)), (a.get("flight") or "").strip() or None, ground))
    return out


@names_the_file
def read_aircraft_json(paths: PathArg | Sequence[PathArg], airport: Airport | str, *, validate: bool = True,
                       **validate_kwargs: Any) -> pd.DataFrame:
    """readsb / dump1090 ``aircraft.json`` snapshots (files, or a directory of ``*.json``) → reports.

    Snapshots are read in order of their ``now``; an aircraft whose position did not change
    between snapshots (same ``now − seen_pos``) is one report (the repeats are counted as
    ``duplicate`` in ``attrs["assembly"]``).
    """
    if isinstance(paths, (str, os.PathLike)):
        p = Path(paths)
        paths = sorted(p.glob("*.json")) if p.is_dir() else [p]
    snaps = sorted((_load_json(p) for p in paths), key=lambda s: float(s.get("now", 0.0)))
    obs = [o for s in snaps for o in sorted(aircraft_json_observations(s), key=lambda o: o.t)]
    return _assembled(obs, airport, "aircraft_json", validate, {"reorder_s": math.inf}, validate_kwargs)


def trace_observations(trace: dict) -> list[Observation]:
    """The points of one readsb trace (``icao``, ``timestamp`` s; ``trace`` rows ``[dt, lat, lon,
    alt ft | "ground" | null, gs kt, track deg, flags, vertical rate ft/min, …]``). Points flagged
    stale (flags bit 0) are skipped."""
    if "icao" not in trace or "trace" not in trace:
        raise ValueError("a readsb trace has the keys 'icao', 'timestamp' and 'trace'")
    t0 = float(trace.get("timestamp", 0.0))
    icao = str(trace["icao"]).strip().lower().lstrip("~")
    out = []
    for row in trace["trace"]:
        if len(row) < 8:
            raise ValueError(f"trace {icao}: a point has {len(row)} fields, expected at least 8")
        flags = int(row[6] or 0)
        if flags & 1:
            continue
        alt, ground = _alt(row[3])
        num = lambda v: _NAN if v is None else float(v)  # noqa: E731
        out.append(Observation(icao, t0 + float(row[0]), num(row[1]), num(row[2]), alt, num(row[4]), num(row[5]),
                               num(row[7]), None, ground))
    return out


@names_the_file
def read_trace_json(paths: PathArg | Sequence[PathArg], airport: Airport | str, *, validate: bool = True,
                    **validate_kwargs: Any) -> pd.DataFrame:
    """readsb trace files (``trace_full_<hex>.json``, plain or gzip; or a directory of them) → reports."""
    if isinstance(paths, (str, os.PathLike)):
        p = Path(paths)
        paths = sorted(p.glob("*.json*")) if p.is_dir() else [p]
    obs = sorted((o for p in paths for o in trace_observations(_load_json(p))), key=lambda o: o.t)
    return _assembled(obs, airport, "trace_json", validate, {}, validate_kwargs)


# -------------------------------------------------------------------------------- raw Mode S


class ModeSDecoder:
    """DF17/18 extended squitters → :class:`Observation` with ``pyModeS`` (one message at a time).

    Positions are resolved against the airport's reference point, or ``reference`` (lat, lon deg)
    when given (pyModeS ``reference=`` airborne, ``surface_ref=`` surface; module docstring). Messages with a bad CRC, other downlink
    formats and type codes that carry none of position, altitude, velocity or callsign give None.

    Attributes
    ----------
    counts : Counter
        ``messages``, ``crc_fail``, ``not_adsb``, ``undecodable``, ``used``.
    """

    def __init__(self, airport: Airport | str | None, reference: tuple[float, float] | None = None):
        import pyModeS

        if reference is None:
            if airport is None:
                raise ValueError("ModeSDecoder needs an airport or a reference (lat, lon)")
            ap = load_airport(airport) if isinstance(airport, str) else airport
            lat, lon, _ = ap.frame.to_geodetic(0.0, 0.0)
            reference = (float(lat), float(lon))
        self._ref = (float(reference[0]), float(reference[1]))
        self._decode = pyModeS.decode
        self.counts: Counter = Counter()

    def decode(self, msg: str, t: float) -> Observation | None:
        """Decode one message (hex) received at ``t`` (POSIX s)."""
        self.counts["messages"] += 1
        try:
            d = self._decode(msg, reference=self._ref, surface_ref=self._ref)
        except Exception:  # noqa: BLE001 - pyModeS raises several types for malformed input
            self.counts["undecodable"] += 1
            return None
        if not d.get("crc_valid"):
            self.counts["crc_fail"] += 1
            return None
        if d.get("df") not in (17, 18):
            self.counts["not_adsb"] += 1
            return None
        tc = d.get("typecode") or 0
        icao = str(d["icao"]).lower()
        num = lambda k: _NAN if d.get(k) is None else float(d[k])  # noqa: E731
        if 1 <= tc <= 4:
            obs = Observation(icao, t, callsign=(d.get("callsign") or "").strip("_ ") or None)
        elif 5 <= tc <= 8:
            obs = Observation(icao, t, num("latitude"), num("longitude"), on_ground=True)
        elif 9 <= tc <= 18:
            obs = Observation(icao, t, num("latitude"), num("longitude"), num("altitude"))
        elif tc == 19:
            obs = Observation(icao, t, gs_kt=num("groundspeed"), track_deg=num("track"), vr_fpm=num("vertical_rate"))
        else:
            return None
        self.counts["used"] += 1
        return obs


def beast_frames(buf: bytes) -> tuple[list[tuple[int, int, bytes]], bytes]:
    """Split a Beast byte stream into frames; returns (frames, the incomplete rest).

    A frame is ``0x1a``, a type (``'1'`` Mode A/C, ``'2'`` Mode S short, ``'3'`` Mode S long,
    ``'4'`` status), a 6-byte MLAT counter, a signal byte and the payload; a ``0x1a`` inside the
    frame is doubled. Returns ``(type, mlat_ticks, payload)`` of Mode S frames (types 2 and 3);
    bytes before the first ``0x1a`` are skipped.
    """
    frames = []
    i, n = 0, len(buf)
    while True:
        i = buf.find(b"\x1a", i)
        if i < 0 or i + 1 >= n:
            return frames, (buf[i:] if i >= 0 else b"")
        kind = buf[i + 1]
        if kind not in _BEAST_LEN:
            i += 1
            continue
        need = 7 + _BEAST_LEN[kind]
        body = bytearray()
        j = i + 2
        while len(body) < need and j < n:
            b = buf[j]
            if b == _BEAST_ESC:
                if j + 1 >= n:
                    break
                if buf[j + 1] != _BEAST_ESC:  # an unescaped marker: this frame is cut short
                    break
                j += 1
            body.append(b)
            j += 1
        if len(body) < need:
            if j >= n or (j + 1 >= n and buf[j] == _BEAST_ESC):
                return frames, buf[i:]
            i = j  # malformed frame: resynchronise on the next marker
            continue
        if kind in (0x32, 0x33):
            frames.append((kind, int.from_bytes(body[:6], "big"), bytes(body[7:])))
        i = j


def beast_frame(msg: str, ticks: int, signal: int = 0xC0) -> bytes:
    """One Mode S message (hex, 14 or 28 digits) as a Beast frame with MLAT counter ``ticks``."""
    payload = bytes.fromhex(msg)
    kind = {7: 0x32, 14: 0x33}.get(len(payload))
    if kind is None:
        raise ValueError(f"a Mode S message has 7 or 14 bytes, got {len(payload)}")
    body = (int(ticks) % (1 << 48)).to_bytes(6, "big") + bytes([signal & 0xFF]) + payload
    return bytes([_BEAST_ESC, kind]) + body.replace(b"\x1a", b"\x1a\x1a")


def avr_messages(line: str) -> tuple[str, int | None] | None:
    """One AVR line → (message hex, MLAT ticks or None). ``*<hex>;`` or ``@<12 hex ticks><hex>;``."""
    s = line.strip()
    if len(s) < 3 or s[0] not in "*@" or not s.endswith(";"):
        return None
    body = s[1:-1]
    if s[0] == "@":
        return body[12:], int(body[:12], 16)
    return body, None


def avr_line(msg: str, ticks: int | None = None) -> str:
    """A message as an AVR line (with newline): ``@`` and the MLAT counter when ``ticks`` is given."""
    return f"@{int(ticks) % (1 << 48):012X}{msg.upper()};\n" if ticks is not None else f"*{msg.upper()};\n"


def _raw_observations(items: Iterable[tuple[str, float]], decoder: ModeSDecoder) -> Iterator[Observation]:
    for msg, t in items:
        o = decoder.decode(msg, t)
        if o is not None:
            yield o


@names_the_file
def read_beast(path: PathArg, airport: Airport | str, *, epoch: float = 0.0, hz: float = BEAST_HZ,
               validate: bool = True, **validate_kwargs: Any) -> pd.DataFrame:
    """A recorded Beast stream → reports; message time = ``epoch`` + MLAT ticks / ``hz`` (POSIX s).

    Parameters
    ----------
    path : path-like
    airport : Airport or str
        Also the decoding reference (:class:`ModeSDecoder`).
    epoch : float, POSIX s
        The time of MLAT counter 0 (``hier-intent replay`` counts from its ``--start``).
    hz : float
        Counter rate (12 MHz: dump1090, readsb).
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such file: {p}")
    frames, _ = beast_frames(p.read_bytes())
    dec = ModeSDecoder(airport)
    obs = _raw_observations(((pl.hex(), epoch + ticks / hz) for _, ticks, pl in frames), dec)
    out = _assembled(obs, airport, "beast", validate, {"reorder_s": math.inf}, validate_kwargs)
    out.attrs["decoding"] = dict(dec.counts)
    return out


@names_the_file
def read_avr(path: PathArg, airport: Airport | str, *, epoch: float = 0.0, hz: float = BEAST_HZ,
             validate: bool = True, **validate_kwargs: Any) -> pd.DataFrame:
    """AVR hex lines → reports. Lines without an MLAT counter (``*…;``) need one per line: they
    are given times ``epoch``, ``epoch`` + 1 µs, … in file order (use ``@`` lines for real times)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such file: {p}")
    items = []
    for k, ln in enumerate(p.read_text().splitlines()):
        m = avr_messages(ln)
        if m is not None:
            items.append((m[0], epoch + (m[1] / hz if m[1] is not None else k * 1e-6)))
    dec = ModeSDecoder(airport)
    out = _assembled(_raw_observations(items, dec), airport, "avr", validate, {"reorder_s": math.inf},
                     validate_kwargs)
    out.attrs["decoding"] = dict(dec.counts)
    return out


# -------------------------------------------------------------------------------- DF17 encoders (replay)


def _cpr_nl(lat: float) -> int:
    from pyModeS.util import cprNL

    return int(cprNL(lat))


def _cpr_encode(lat: float, lon: float, odd: bool) -> tuple[int, int]:
    """Airborne CPR encoding (17 bits; ICAO Doc 9871 §C.2.6.7), the inverse pyModeS decodes."""
    i = 1 if odd else 0
    dlat = 360.0 / (60 - i)
    yz = math.floor((1 << 17) * (lat % dlat) / dlat + 0.5)
    rlat = dlat * (yz / (1 << 17) + math.floor(lat / dlat))
    dlon = 360.0 / max(_cpr_nl(rlat) - i, 1)
    xz = math.floor((1 << 17) * (lon % dlon) / dlon + 0.5)
    return yz & 0x1FFFF, xz & 0x1FFFF


def _with_parity(head: int) -> str:
    """DF17 message (88 bits before parity) → 28 hex digits with the CRC (pyModeS's CRC-24)."""
    from pyModeS.util import crc

    msg = f"{head:022X}000000"
    return msg[:22] + f"{crc(msg):06X}"


def _df17(icao24: str, me: int) -> str:
    return _with_parity((17 << 83) | (5 << 80) | (int(icao24, 16) << 56) | me)


def adsb_position(icao24: str, lat: float, lon: float, alt_ft: float, odd: bool) -> str:
    """A DF17 airborne position (type code 11, barometric altitude in 25-ft steps, CPR even/odd)."""
    n = int(round((alt_ft + 1000.0) / 25.0))
    if not 0 <= n < (1 << 11):
        raise ValueError(f"altitude {alt_ft} ft cannot be encoded in 25-ft steps")
    alt12 = ((n >> 4) << 5) | (1 << 4) | (n & 0xF)  # the Q bit (25 ft) between bits 7 and 8
    yz, xz = _cpr_encode(lat, lon, odd)
    me = (11 << 51) | (alt12 << 36) | (int(odd) << 34) | (yz << 17) | xz
    return _df17(icao24, me)


def adsb_velocity(icao24: str, gs_kt: float, track_deg: float, vr_fpm: float) -> str:
    """A DF17 airborne velocity (type code 19, subtype 1: ground speed, 1-kt and 64-ft/min steps)."""
    tr = math.radians(track_deg)
    ve, vn = gs_kt * math.sin(tr), gs_kt * math.cos(tr)
    vew, vns = min(int(round(abs(ve))) + 1, 1023), min(int(round(abs(vn))) + 1, 1023)
    vr = 0 if vr_fpm != vr_fpm else min(int(round(abs(vr_fpm) / 64.0)) + 1, 511)
    me = ((19 << 51) | (1 << 48) | (int(ve < 0) << 42) | (vew << 32) | (int(vn < 0) << 31) | (vns << 21)
          | (int(vr_fpm < 0) << 19) | (vr << 10))
    return _df17(icao24, me)
