"""Atheris harness for the readers (issue #17): any bytes give a table or a DataValidationError.

Run (atheris is not a dependency; ``pip install atheris`` first)::

    python fuzz/fuzz_readers.py -atheris_runs=100000

Each input is written as a reports parquet file and as a TrajAir text file and read back; any
exception other than :class:`hier_intent.io.DataValidationError` is a finding (atheris stops and
writes the input to ``crash-*``).
"""

import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports():
    from hier_intent.io import DataValidationError, read_reports, read_trajair

TMP = Path(tempfile.mkdtemp(prefix="hier-intent-fuzz-"))
(TMP / "tj" / "train").mkdir(parents=True)


def one_input(data: bytes) -> None:
    """Feed ``data`` to the parquet reports reader and to the TrajAir reader."""
    p = TMP / "r.parquet"
    p.write_bytes(data)
    try:
        read_reports(p)
    except DataValidationError:
        pass
    (TMP / "tj" / "train" / "3_1_fled.txt").write_bytes(data)
    try:
        read_trajair(TMP / "tj")
    except DataValidationError:
        pass


if __name__ == "__main__":
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
