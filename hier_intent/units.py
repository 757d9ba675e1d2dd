"""Units and frames: the one place where aviation units and geodetic coordinates are converted.

Everything inside the library is SI (metres, seconds, radians) in a local East-North-Up (ENU)
frame whose origin is an airport reference point (docs/thesis.md, "Coordinates"): ξ east, η north,
z up. Feet, knots, ft/min, degrees and latitude/longitude appear only at the edges (readers,
writers, the command line, plots) and are converted here, exactly once.

Heading and track conventions (thesis §2.2, "Derived quantities"):

* heading / track ψ is measured clockwise from true north, ψ = atan2(ξ̇, η̇), in [0, 2π);
* turn rate ψ̇ is positive to the right (clockwise seen from above);
* flight path angle γ = atan(ż / V).

Geodetic conversions use :mod:`pymap3d` (WGS-84); no home-made geodesy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

__all__ = [
    "time_seconds",
    "utc_iso",
    "utc_seconds",
    "FT",
    "KT",
    "FPM",
    "NM",
    "DEG",
    "ft_to_m",
    "m_to_ft",
    "kt_to_mps",
    "mps_to_kt",
    "fpm_to_mps",
    "mps_to_fpm",
    "deg_to_rad",
    "rad_to_deg",
    "wrap_pi",
    "wrap_2pi",
    "heading_from_velocity",
    "velocity_from_heading",
    "flight_path_angle",
    "LocalFrame",
]

#: One foot in metres (international foot).
FT = 0.3048
#: One knot in metres per second.
KT = 1852.0 / 3600.0
#: One foot per minute in metres per second.
FPM = FT / 60.0
#: One nautical mile in metres.
NM = 1852.0
#: One degree in radians.
DEG = np.pi / 180.0


def ft_to_m(x):
    """Feet → metres."""
    return np.asarray(x, dtype=float) * FT


def m_to_ft(x):
    """Metres → feet."""
    return np.asarray(x, dtype=float) / FT


def kt_to_mps(x):
    """Knots → metres per second."""
    return np.asarray(x, dtype=float) * KT


def mps_to_kt(x):
    """Metres per second → knots."""
    return np.asarray(x, dtype=float) / KT


def fpm_to_mps(x):
    """Feet per minute → metres per second."""
    return np.asarray(x, dtype=float) * FPM


def mps_to_fpm(x):
    """Metres per second → feet per minute."""
    return np.asarray(x, dtype=float) / FPM


def deg_to_rad(x):
    """Degrees → radians."""
    return np.asarray(x, dtype=float) * DEG


def rad_to_deg(x):
    """Radians → degrees."""
    return np.asarray(x, dtype=float) / DEG


def wrap_pi(a):
    """Wrap an angle (rad) to [-π, π)."""
    a = np.asarray(a, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def wrap_2pi(a):
    """Wrap an angle (rad) to [0, 2π)."""
    return np.asarray(a, dtype=float) % (2.0 * np.pi)


def heading_from_velocity(v_east, v_north):
    """Track angle ψ = atan2(ξ̇, η̇) (rad), clockwise from north, in [0, 2π).

    Parameters
    ----------
    v_east, v_north : array_like, m/s
        East and north velocity components (any matching shapes).
    """
    return wrap_2pi(np.arctan2(v_east, v_north))


def velocity_from_heading(speed, heading):
    """Inverse of :func:`heading_from_velocity`: returns ``(v_east, v_north)`` in m/s.

    Parameters
    ----------
    speed : array_like, m/s
    heading : array_like, rad clockwise from north
    """
    speed = np.asarray(speed, dtype=float)
    heading = np.asarray(heading, dtype=float)
    return speed * np.sin(heading), speed * np.cos(heading)


def flight_path_angle(v_up, speed):
    """Flight path angle γ = atan(ż / V) (rad)."""
    return np.arctan2(np.asarray(v_up, dtype=float), np.asarray(speed, dtype=float))


@dataclass(frozen=True)
class LocalFrame:
    """A local East-North-Up frame about an airport reference point (WGS-84).

    Parameters
    ----------
    lat0_deg, lon0_deg : float, degrees
        Geodetic latitude and longitude of the origin.
    h0_m : float, metres
        Ellipsoidal height of the origin. Altitudes inside the library are heights above this
        origin, so ``h0_m`` is normally the field elevation (treated as the datum: the geoid
        separation is ignored, which cancels because every altitude is measured relative to it).
    """

    lat0_deg: float
    lon0_deg: float
    h0_m: float = 0.0

    def to_enu(self, lat_deg, lon_deg, h_m=None):
        """Geodetic (deg, deg, m) → local ENU (m). Returns ``(east, north, up)`` arrays."""
        lat = np.asarray(lat_deg, dtype=float)
        lon = np.asarray(lon_deg, dtype=float)
        h = np.full_like(lat, self.h0_m) if h_m is None else np.asarray(h_m, dtype=float)
        e, n, u = pymap3d.geodetic2enu(lat, lon, h, self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.asarray(e), np.asarray(n), np.asarray(u)

    def to_geodetic(self, east, north, up=None):
        """Local ENU (m) → geodetic. Returns ``(lat_deg, lon_deg, h_m)`` arrays."""
        e = np.asarray(east, dtype=float)
        n = np.asarray(north, dtype=float)
        u = np.zeros_like(e) if up is None else np.asarray(up, dtype=float)
        lat, lon, h = pymap3d.enu2geodetic(e, n, u, self.lat0_deg, self.lon0_deg, self.h0_m)
        return np.asarray(lat), np.asarray(lon), np.asarray(h)


def time_seconds(t) -> np.ndarray:
    """Report times as float seconds: POSIX seconds for timezone-aware timestamps, floats as they are.

    Parameters
    ----------
    t : array-like, pandas Series or Index
        Float seconds, timezone-aware pandas timestamps, or numpy ``datetime64`` (read as UTC).

    Returns
    -------
    (N,) float, s

    Raises
    ------
    ValueError
        For pandas timestamps without a time zone, or values that are neither numbers nor times.
    """
    import pandas as pd

    if isinstance(t, (pd.Series, pd.Index)):
        if pd.api.types.is_datetime64_any_dtype(t):
            tz = t.dt.tz if isinstance(t, pd.Series) else t.tz
            if tz is None:
                raise ValueError("column t holds timestamps without a time zone; "
                                 "use float seconds or timezone-aware UTC timestamps")
            utc = t.dt.tz_convert("UTC") if isinstance(t, pd.Series) else t.tz_convert("UTC")
            return np.asarray((utc - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1), dtype=float)
        if not pd.api.types.is_numeric_dtype(t) or pd.api.types.is_bool_dtype(t):
            raise ValueError(f"column t must be float seconds or UTC timestamps, got dtype {t.dtype}")
        return t.to_numpy(dtype=float)
    a = np.asarray(t)
    if np.issubdtype(a.dtype, np.datetime64):
        return (a - np.datetime64(0, "s")) / np.timedelta64(1, "s")
    return a.astype(float)


def utc_iso(t) -> list[str]:
    """POSIX seconds → UTC ISO 8601 strings with milliseconds, e.g. ``"2026-12-20T04:51:33.250Z"``.

    Parameters
    ----------
    t : float or array_like, s since 1970-01-01 UTC

    Returns
    -------
    list of str (one per element; a scalar gives a list of one)
    """
    ms = np.round(np.atleast_1d(np.asarray(t, dtype=float)) * 1000.0).astype("int64")
    text = np.datetime_as_string(ms.astype("datetime64[ms]"), unit="ms")
    return [s + "Z" for s in text.tolist()]


def utc_seconds(text) -> np.ndarray:
    """UTC ISO 8601 strings (``Z`` or ``+00:00`` suffix, or none: read as UTC) → POSIX seconds.

    Inverse of :func:`utc_iso`; another offset is converted to UTC. Raises ``ValueError`` for text
    that is no time.
    """
    import pandas as pd

    ts = pd.to_datetime(pd.Series(np.atleast_1d(np.asarray(text, dtype=object))), utc=True, format="ISO8601")
    return time_seconds(ts)
