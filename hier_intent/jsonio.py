"""Strict JSON out: one policy for every metrics, report and settings file the project writes.

* :func:`to_jsonable` — numpy scalars and arrays as Python numbers and lists, tuples and sets
  as lists (sets sorted), :class:`pathlib.Path` as strings, enums by value, and every NaN or
  ±inf as ``null``. The output is strict JSON (RFC 8259 has no NaN).
* :func:`dumps` — :func:`json.dumps` of :func:`to_jsonable` with ``allow_nan=False``.
* :func:`write_json` — :func:`dumps` written atomically (a temporary file in the same
  directory, then :func:`os.replace`), so a reader never sees half a file and an interrupted
  run leaves the earlier file intact.

Example
-------
>>> from hier_intent.jsonio import dumps
>>> dumps({"rms": float("nan"), "n": 3})
'{"rms": null, "n": 3}'
"""

from __future__ import annotations

import enum
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["to_jsonable", "dumps", "write_json", "write_text_atomic"]


def to_jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types, NaN and ±inf as ``None`` (see the module docstring)."""
    if isinstance(obj, dict):
        return {str(to_jsonable(k)) if not isinstance(k, str) else k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj)]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj: Any, indent: int | None = None, sort_keys: bool = False) -> str:
    """Strict JSON text of ``obj`` (NaN / ±inf → ``null``; raises ``TypeError`` on other types)."""
    return json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file in the same directory, then rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 1,
               sort_keys: bool = False) -> Path:
    """Write ``obj`` as strict JSON (:func:`dumps`, trailing newline) to ``path``, atomically."""
    return write_text_atomic(path, dumps(obj, indent=indent, sort_keys=sort_keys) + "\n")
