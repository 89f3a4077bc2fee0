"""Fast typed CSV reading with exact one-line diagnostics for bad files.

The fast path is one multi-threaded Polars read with a fixed schema. Only when that fails, or
when a value is missing or NaN, the slow path reads the file as text to name the first bad
row (as a 1-based line number of the file, header = line 1) and column.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.errors import InputError

#: Column dtypes the adapters ask for.
Schema = dict[str, type[pl.DataType] | pl.DataType]
#: Column -> closed interval its values must lie in (plausible physical ranges: a position of
#: 1e30 m or a negative vehicle length is bad input, not data).
Bounds = dict[str, tuple[float, float]]


def file_problem(path: Path) -> str | None:
    """Why ``path`` is not a regular file to read (None: it is one), in words a user acts on."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        return f"a link to {os.readlink(path)}, which does not exist"
    if not path.exists():
        return "file not found"
    if path.is_dir():
        return "is a folder, not a file"
    if not path.is_file():
        return "is not a regular file (a FIFO, socket or device): copy the data into a file"
    if not os.access(path, os.R_OK):
        return "cannot be read (permission denied)"
    return None


def check_file(path: Path) -> None:
    """One line naming ``path`` when it is not a regular, readable file."""
    problem = file_problem(path)
    if problem is not None:
        raise InputError(path, problem)


def read_header(path: Path) -> list[str]:
    """The column names of a CSV file; an empty file is an error."""
    check_file(path)
    with path.open("r", encoding="utf-8-sig", errors="replace") as fh:
        first = fh.readline()
    if not first.strip():
        raise InputError(path, "empty file (no header row)")
    return [c.strip() for c in first.rstrip("\r\n").split(",")]


def _first_invalid_utf8_line(path: Path) -> int | None:
    """The 1-based line of the first byte sequence that is not UTF-8, or None."""
    with path.open("rb") as fh:
        for i, line in enumerate(fh, 1):
            try:
                line.decode("utf-8")
            except UnicodeDecodeError:
                return i
    return None


def _strip_names(names: list[str]) -> list[str]:
    return [n.strip() for n in names]  # "track_id, frame_id, ..." occurs: names are read without the spaces


def _first_bad_row(path: Path, column: str, dtype: pl.DataType) -> tuple[int, str]:
    raw = pl.scan_csv(path, glob=False, infer_schema=False,
                      with_column_names=_strip_names).select(column).collect()[column]
    cast = raw.str.strip_chars().cast(dtype, strict=False)
    bad = (raw.is_not_null() & cast.is_null()).arg_true()
    if len(bad):
        i = int(bad[0])
        return i, f"column '{column}': '{raw[i]}' is not a valid {dtype}"
    i = int(raw.is_null().arg_true()[0]) if raw.null_count() else -1
    return i, f"column '{column}': empty value"


def read_typed_csv(path: Path, schema: Schema, bounds: Bounds | None = None) -> pl.DataFrame:
    """Read the columns of ``schema`` from a CSV with those dtypes; every value must be present
    and inside its ``bounds``.

    Raises InputError naming the file, the line and the column for a missing column, an empty
    file, a header-only file, a byte that is not UTF-8, a non-numeric, empty, NaN, infinite or
    out-of-range value.
    """
    header = read_header(path)
    missing = [c for c in schema if c not in header]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} (header: {','.join(header)})")
    try:
        df = pl.scan_csv(path, glob=False, schema_overrides=schema,
                         with_column_names=_strip_names).select(list(schema)).collect()
    except (pl.exceptions.ComputeError, pl.exceptions.InvalidOperationError, pl.exceptions.SchemaError):
        line = _first_invalid_utf8_line(path)
        if line is not None:
            raise InputError(path, f"line {line}: not UTF-8 text (an invalid byte)") from None
        for col, dtype in schema.items():
            row, problem = _first_bad_row(path, col, pl.DataType.from_python(dtype)
                                          if not isinstance(dtype, pl.DataType) else dtype)
            if row >= 0:
                raise InputError(path, f"line {row + 2}: {problem}") from None
        raise InputError(path, "cannot be parsed as CSV") from None
    if df.height == 0:
        raise InputError(path, "no data rows (header only)")
    for col in df.columns:
        series = df[col]
        nulls = series.is_null()
        if series.dtype.is_float():
            nulls = nulls | series.is_nan()
        if nulls.any():
            i = int(nulls.arg_true()[0])
            what = "empty value" if series[i] is None else "NaN"
            raise InputError(path, f"line {i + 2}: column '{col}': {what}")
        if series.dtype.is_float() and series.is_infinite().any():
            i = int(series.is_infinite().arg_true()[0])
            raise InputError(path, f"line {i + 2}: column '{col}': infinite value")
    for col, (lo, hi) in (bounds or {}).items():
        outside = (df[col] < lo) | (df[col] > hi)
        if outside.any():
            i = int(outside.arg_true()[0])
            raise InputError(path, f"line {i + 2}: column '{col}': {df[col][i]!r} is outside [{lo:g}, {hi:g}]")
    return df


def check_unique(path: Path, df: pl.DataFrame, column: str) -> None:
    """Every value of ``column`` occurs once (a repeated id would silently win over the first)."""
    again = ~df[column].is_first_distinct()
    if again.any():
        i = int(again.arg_true()[0])
        raise InputError(path, f"line {i + 2}: column '{column}': {df[column][i]!r} repeats an earlier row")


def check_track_rows(path: Path, track: np.ndarray, frame: np.ndarray) -> None:
    """Rows must be grouped by track, each track's frames ascending by exactly one.

    Names the first offending line: a repeated (track, frame), frames out of order, a gap in a
    track's frames, or a track whose rows are split into several blocks.
    """
    n = len(track)
    if n < 2:
        return
    same = track[1:] == track[:-1]
    step = np.diff(frame)
    for mask, problem in (
        (same & (step == 0), "duplicate (track, frame)"),
        (same & (step < 0), "rows not sorted by frame within the track"),
        (same & (step > 1), "frames not contiguous (gap) within the track"),
    ):
        hits = np.flatnonzero(mask)
        if len(hits):
            i = int(hits[0]) + 1
            raise InputError(path, f"line {i + 2}: {problem}: track {track[i]}, frame {frame[i]}")
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    ids = track[starts]
    _, first = np.unique(ids, return_index=True)
    if len(first) != len(ids):
        seen = np.zeros(len(ids), dtype=bool)
        seen[first] = True
        j = int(np.flatnonzero(~seen)[0])
        raise InputError(path, f"line {int(starts[j]) + 2}: rows not sorted by track: track {ids[j]} appears again")
