"""Fast typed CSV reading with exact one-line diagnostics for bad files.

The fast path is one multi-threaded Polars read with a fixed schema. Only when that fails, or
when a value is missing or NaN, the slow path reads the file as text to name the first bad
row (as a 1-based line number of the file, header = line 1) and column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from pipeline.errors import InputError

#: Column dtypes the adapters ask for.
Schema = dict[str, type[pl.DataType] | pl.DataType]


def read_header(path: Path) -> list[str]:
    """The column names of a CSV file; an empty file is an error."""
    if not path.is_file():
        raise InputError(path, "file not found")
    with path.open("r", encoding="utf-8-sig", errors="replace") as fh:
        first = fh.readline()
    if not first.strip():
        raise InputError(path, "empty file (no header row)")
    return [c.strip() for c in first.rstrip("\r\n").split(",")]


def _first_bad_row(path: Path, column: str, dtype: pl.DataType) -> tuple[int, str]:
    raw = pl.read_csv(path, columns=[column], infer_schema=False)[column]
    cast = raw.str.strip_chars().cast(dtype, strict=False)
    bad = (raw.is_not_null() & cast.is_null()).arg_true()
    if len(bad):
        i = int(bad[0])
        return i, f"column '{column}': '{raw[i]}' is not a valid {dtype}"
    i = int(raw.is_null().arg_true()[0]) if raw.null_count() else -1
    return i, f"column '{column}': empty value"


def read_typed_csv(path: Path, schema: Schema) -> pl.DataFrame:
    """Read the columns of ``schema`` from a CSV with those dtypes; every value must be present.

    Raises InputError naming the file, the line and the column for a missing column, an empty
    file, a header-only file, a non-numeric, empty or NaN value.
    """
    header = read_header(path)
    missing = [c for c in schema if c not in header]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} (header: {','.join(header)})")
    try:
        df = pl.read_csv(path, columns=list(schema), schema_overrides=schema)
    except (pl.exceptions.ComputeError, pl.exceptions.InvalidOperationError, pl.exceptions.SchemaError):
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
    return df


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
