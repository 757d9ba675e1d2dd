"""Output safety: never write over an input or an earlier result, never leave half a file.

Every command that writes uses these three helpers:

* :func:`check_output` — before any computing: refuse an output that equals, lies inside, or
  contains an input; refuse an existing file or non-empty directory unless ``overwrite``; check
  that the place can be written (the nearest existing parent is a writable directory).
* :func:`atomic_path` — a temporary sibling of a file to write (any writer: parquet, PNG, a
  model file); renamed over the destination only when the writer succeeded, removed otherwise,
  so an interrupted run leaves the old file or the new one, never half of one. Text and JSON go
  through :func:`hier_intent.jsonio.write_text_atomic` / :func:`hier_intent.jsonio.write_json`.
* :func:`atomic_directory` — a temporary sibling directory filled by the caller, which then
  replaces the destination as a whole: with ``overwrite`` no stale file of the earlier result
  survives, and an interrupted run leaves the earlier directory intact.

Errors are :class:`OutputError` (a ``ValueError``: the command line prints it as one line and
exits with status 2).

Example
-------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> out = check_output(d / "pred.parquet", inputs=[d / "reports.parquet"])
>>> with atomic_path(out) as tmp:
...     _ = tmp.write_bytes(b"data")
>>> out.read_bytes()
b'data'
>>> try:
...     check_output(out, inputs=[])
... except OutputError as exc:
...     print(str(exc).endswith("exists (pass --overwrite to replace it)"))
True
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Optional, Union

__all__ = ["OutputError", "check_output", "check_writable_dir", "atomic_path", "atomic_directory"]

PathLike = Union[str, "os.PathLike[str]"]


class OutputError(ValueError):
    """An output that must not be written (one line; the CLI exits with status 2)."""


def _within(a: Path, b: Path) -> bool:
    """True when resolved path ``a`` equals ``b`` or lies inside it."""
    return a == b or b in a.parents


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _nearest_existing(p: Path) -> Path:
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable_dir(directory: PathLike, flag: str = "--out") -> None:
    """Raise :class:`OutputError` unless ``directory`` (or, if it does not exist yet, its nearest
    existing ancestor) is a directory this process may create files in."""
    d = _nearest_existing(Path(directory).resolve())
    if not d.is_dir():
        raise OutputError(f"{flag}: cannot create {directory}: {d} is not a directory")
    if not os.access(d, os.W_OK | os.X_OK):
        raise OutputError(f"{flag}: cannot write in {d} (permission denied)")


def check_output(path: PathLike, *, inputs: Iterable[Optional[PathLike]] = (), overwrite: bool = False,
                 kind: str = "file", flag: str = "--out") -> Path:
    """Check, before any computing, that ``path`` may be written; return it as a :class:`Path`.

    Parameters
    ----------
    path : path-like
        The output file (``kind="file"``) or directory (``kind="dir"``).
    inputs : iterable of path-like or None
        The command's inputs (files or directories; None entries are skipped). The output may not
        equal one, lie inside one, or (a directory output) contain one.
    overwrite : bool
        Allow replacing an existing file / a non-empty directory (``--overwrite``).
    kind : {"file", "dir"}
    flag : str
        The option named in the error (``--out``, ``--json``, ``--figure``, …).

    Raises
    ------
    OutputError
        The output is an input (or inside / around one), exists without ``overwrite``, is a
        directory where a file is expected (or the reverse), or cannot be created.
    """
    if kind not in ("file", "dir"):
        raise ValueError(f"kind must be 'file' or 'dir', got {kind!r}")
    p = Path(path)
    rp = p.resolve()
    for inp in inputs:
        if inp is None:
            continue
        ri = Path(inp).resolve()
        if _within(rp, ri) or (kind == "dir" and _within(ri, rp)):
            what = "is" if rp == ri else "lies inside" if _within(rp, ri) else "contains"
            raise OutputError(f"{flag} {p} {what} the input {inp}: refusing to write over the input")
    if p.exists():
        if kind == "file" and p.is_dir():
            raise OutputError(f"{flag}: {p} is a directory, expected a file path")
        if kind == "dir" and not p.is_dir():
            raise OutputError(f"{flag}: {p} exists and is not a directory")
        if not overwrite and (kind == "file" or any(p.iterdir())):
            raise OutputError(f"{flag}: {p} exists (pass --overwrite to replace it)")
    check_writable_dir(p if kind == "dir" and p.is_dir() else p.parent, flag)
    return p


@contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """A temporary file path next to ``path`` (same suffix, so writers infer the format); on a clean
    exit it replaces ``path`` (:func:`os.replace`), on any exception (``KeyboardInterrupt`` too)
    it is removed and ``path`` is left as it was. Parent directories are created."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=f".tmp{dest.suffix}", dir=dest.parent)
    except OSError as exc:  # name the file the user asked for, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(dest)) from None
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a result file gets the usual mode
    try:
        yield tmp
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_directory(path: PathLike) -> Iterator[Path]:
    """A temporary directory next to ``path``; on a clean exit it replaces ``path`` as a whole (the
    earlier directory, stale files included, is removed), on any exception it is removed and
    ``path`` is left as it was. Check ``overwrite`` first with :func:`check_output` (``kind="dir"``)."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if dest.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".old", dir=dest.parent))
        os.replace(dest, old / "d")  # a rename: the earlier result stays whole until the new one is in place
    try:
        os.replace(tmp, dest)
    except BaseException:
        if old is not None:
            os.replace(old / "d", dest)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
