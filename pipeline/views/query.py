"""DuckDB over the staged Parquet: one view per table, named as in docs/design.md §6.

Views read hive partitions (dataset, location, split) from the folder names. Map tables belong
to a location, not a recording; their views add a NULL ``recording`` column so that every view
has dataset, location and recording.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import duckdb
import polars as pl
import pyarrow as pa

from pipeline.errors import InputError
from pipeline.infra.store import glob_escape

#: View name -> (folder under the data root, whether the table is per location only).
TABLES = {
    "recordings": ("recordings", False),
    "tracks": ("tracks", False),
    "polylines": ("polylines", True),
    "lanelets": ("lanelets", True),
    "samples": ("samples", False),
    "joint_samples": ("joint_samples", False),
    "predictions": ("predictions", False),  # starnet predict: one run per run= partition
}


#: The statements a read-only query may hold (``--unsafe`` lifts the rule).
READ_ONLY = {duckdb.StatementType.SELECT, duckdb.StatementType.EXPLAIN}


#: Which command makes each view's table (said when a query names one that is not there yet).
MADE_BY = {"recordings": "starnet prepare", "tracks": "starnet prepare", "polylines": "starnet prepare",
           "lanelets": "starnet prepare", "samples": "starnet sample", "joint_samples": "starnet sample --joint",
           "predictions": "starnet predict RUN"}


def default_memory_limit() -> str:
    """A quarter of this machine's memory: DuckDB spills or fails beyond it, the machine goes on."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return "2GB"
    return f"{max(total // 4 // 2**20, 256)}MB"


def connect(data: Path, unsafe: bool = False, memory_limit: str | None = None, predictions: Path | None = None
            ) -> duckdb.DuckDBPyConnection:
    """An in-memory DuckDB with a view for every table present under ``data``, using at most
    ``memory_limit`` (DuckDB's spelling, "4GB"; default: :func:`default_memory_limit`);
    ``predictions``: where `starnet predict --out` wrote (default: DATA/predictions). Unless
    ``unsafe``, the connection reads files under those folders only, installs and loads no
    extensions, and its settings are locked (a query cannot lift them)."""
    shown = data
    data = Path(data).resolve()
    if not data.is_dir():
        raise InputError(shown, "data folder not found")
    if predictions is not None and not Path(predictions).is_dir():
        raise InputError(predictions, "predictions folder not found (`starnet predict --out` writes one)")
    folders = {view: data / folder for view, (folder, _) in TABLES.items()}
    if predictions is not None:
        folders["predictions"] = Path(predictions).resolve()
    con = duckdb.connect()
    try:
        con.execute(f"SET memory_limit = '{_quoted(memory_limit or default_memory_limit())}'")
    except duckdb.Error as exc:
        raise InputError("--memory-limit", _one_line(exc)) from None
    found = 0
    for view, (_, per_location) in TABLES.items():
        folder = folders[view]
        if not (folder.is_dir() and next(folder.rglob("*.parquet"), None)):
            continue
        found += 1
        # The folder is data, not a pattern: its glob characters escaped, its quotes doubled.
        pattern = _quoted(glob_escape(folder.as_posix()) + "/**/*.parquet")
        extra = ", NULL::VARCHAR AS recording" if per_location else ""
        con.execute(
            f"CREATE VIEW {view} AS SELECT *{extra} FROM read_parquet('{pattern}', "
            f"hive_partitioning = true, union_by_name = true)"
        )
    if not found:
        raise InputError(shown, "no staged tables here (run 'starnet prepare' first)")
    if not unsafe:
        roots = [data.as_posix().rstrip("/") + "/", folders["predictions"].as_posix().rstrip("/") + "/"]
        # The views' patterns name the folder with its glob characters escaped: allow both spellings.
        spellings = [spelling for root in roots for spelling in (root, glob_escape(root))]
        allowed = ", ".join(f"'{_quoted(r)}'" for r in dict.fromkeys(spellings))
        for setting in (f"allowed_directories = [{allowed}]", "enable_external_access = false",
                        "autoinstall_known_extensions = false", "autoload_known_extensions = false",
                        "lock_configuration = true"):
            con.execute(f"SET {setting}")
    return con


def _quoted(text: str) -> str:
    """``text`` inside a single-quoted SQL string literal."""
    return text.replace("'", "''")


def _one_line(exc: duckdb.Error) -> str:
    """DuckDB's message on one line, its hints ("Did you mean ...") kept, the caret line dropped."""
    lines = [line.strip() for line in str(exc).splitlines()]
    return " ".join(line for line in lines if line and set(line) != {"^"})


def _explained(exc: duckdb.Error, data: Path) -> InputError:
    """A DuckDB error as one line; a view that is not there yet says which command makes it."""
    missing = re.match(r"Catalog Error: Table with name (\w+) does not exist", str(exc))
    if missing and missing.group(1) in MADE_BY:
        name = missing.group(1)
        return InputError("query", f"no {name} under {data} yet: run '{MADE_BY[name]}' first")
    return InputError("query", _one_line(exc))


def open_query(data: Path, sql: str, unsafe: bool = False, memory_limit: str | None = None,
               predictions: Path | None = None) -> duckdb.DuckDBPyRelation | None:
    """The result of ``sql`` over the views of ``data``, not yet fetched (None for a statement
    without one), to read in bounded pieces. Unless ``unsafe``, only SELECT (and EXPLAIN)
    statements run: no COPY, ATTACH, INSTALL, SET, CREATE, INSERT, ..."""
    con = connect(data, unsafe, memory_limit, predictions)
    try:
        if not unsafe:
            for statement in duckdb.extract_statements(sql):
                if statement.type not in READ_ONLY:
                    words = statement.query.split()
                    kind = words[0].upper() if words else statement.type.name
                    raise InputError("query", f"{kind} statements are refused: a query only reads "
                                     "(--unsafe lifts this)")
        return con.sql(sql)
    except duckdb.Error as exc:
        raise _explained(exc, data) from None


def run_query(data: Path, sql: str, unsafe: bool = False, memory_limit: str | None = None,
              predictions: Path | None = None) -> pl.DataFrame:
    """The whole result of ``sql`` over the views of ``data`` (empty for a statement without
    one), as :func:`open_query` reads it. Every DuckDB error, at planning or while the rows are
    read, is one line.

    >>> df = starnet.query(data, "SELECT split, count(*) AS n FROM samples GROUP BY split ORDER BY split")
    >>> df["split"].to_list()
    ['train', 'val']
    """
    result = open_query(data, sql, unsafe, memory_limit, predictions)
    try:
        return result.pl() if result is not None else pl.DataFrame()
    except duckdb.Error as exc:
        raise _explained(exc, data) from None


#: A terminal's row count stops here: counting a result of 10^12 rows would take minutes.
COUNT_CAP = 10_000_000


@dataclass(frozen=True)
class Head:
    """The first rows of a result, and how many rows it has in all (at least ``total`` when
    ``capped``: it has more than :data:`COUNT_CAP`)."""

    rows: pl.DataFrame
    total: int
    capped: bool = False


def head(result: duckdb.DuckDBPyRelation | None, rows: int, data: Path) -> Head:
    """At most ``rows`` rows of a result, fetched alone (what a terminal shows), and its row
    count up to :data:`COUNT_CAP`, which DuckDB computes without keeping the rows."""
    if result is None:
        return Head(pl.DataFrame(), 0)
    try:
        first = result.limit(rows + 1).pl()
        if first.height <= rows:
            return Head(first, first.height)
        total = int(result.limit(COUNT_CAP + 1).aggregate("count(*)").fetchall()[0][0])
    except duckdb.Error as exc:
        raise _explained(exc, data) from None
    return Head(first.head(rows), min(total, COUNT_CAP), capped=total > COUNT_CAP)


def write_result(result: duckdb.DuckDBPyRelation | None, fmt: str, out: TextIO, data: Path,
                 batch_rows: int = 65_536) -> int:
    """Stream a result as CSV (with a header) or as one JSON array of row objects to ``out``,
    ``batch_rows`` rows at a time, so memory stays that of one batch; returns the rows written."""
    if result is None:
        return 0
    written = 0
    try:
        reader = result.to_arrow_reader(batch_rows)
        if fmt == "json":
            out.write("[")
        for batch in reader:
            frame = pl.from_arrow(pa.Table.from_batches([batch]))
            if fmt == "csv":
                out.write(frame.write_csv(include_header=written == 0))
            elif frame.height:
                out.write(("," if written else "") + frame.write_json()[1:-1])
            written += batch.num_rows
        if fmt == "csv" and written == 0:
            out.write(pl.from_arrow(reader.schema.empty_table()).write_csv())
        if fmt == "json":
            out.write("]\n")
    except duckdb.Error as exc:
        raise _explained(exc, data) from None
    return written


#: A result this wide or wider is printed one row at a time, a column per line.
VERTICAL_COLUMNS = 8


def terminal_table(df: pl.DataFrame) -> str:
    """A query result for a terminal: a table (lists cut to their first 4 items, strings to 40
    characters), or, for a few rows of many columns, each row vertically (column, value)."""
    with pl.Config(tbl_rows=50, tbl_cols=-1, fmt_str_lengths=40, fmt_table_cell_list_len=4, tbl_width_chars=200,
                   tbl_hide_dataframe_shape=True, tbl_hide_column_data_types=True):
        if df.width < VERTICAL_COLUMNS or df.height > 5:
            return str(df)
        rows = []
        for i, row in enumerate(df.iter_rows(named=True)):
            rows.append(f"-- row {i + 1} --")
            width = max(len(c) for c in df.columns)
            for name, value in row.items():
                shown = str(value if not isinstance(value, list) or len(value) <= 4 else [*value[:4], "..."])
                rows.append(f"{name:<{width}}  {shown[:100]}")
        return "\n".join(rows)


def _shown_table(result: duckdb.DuckDBPyRelation | None, rows: int, data: Path) -> str:
    """A result's first ``rows`` rows as a terminal table, with a line on how many it left out."""
    first = head(result, rows, data)
    text = terminal_table(first.rows)
    if first.total > first.rows.height:
        more = "more than " if first.capped else ""
        text += (f"\n({first.rows.height:,} rows shown, {more}{first.total - first.rows.height:,} left out: "
                 "--rows N shows more, --format csv --output FILE writes them all)")
    return text if text.endswith("\n") else text + "\n"


def write_query_output(result: duckdb.DuckDBPyRelation | None, fmt: str, rows: int, data: Path,
                       output: Path | None, stdout: TextIO) -> None:
    """`starnet query`'s output: ``fmt`` "table" (its first ``rows`` rows), "csv" or "json"
    (every row, streamed), to ``stdout`` or to ``output``, which appears whole or not at all."""
    text = _shown_table(result, rows, data) if fmt == "table" else None
    if output is None:
        if text is not None:
            stdout.write(text)
        else:
            write_result(result, fmt, stdout, data)
        return
    from pipeline.infra.store import sweep_dead_temporaries, written_atomically

    sweep_dead_temporaries(output)
    with written_atomically(output) as tmp, tmp.open("w", encoding="utf-8", newline="") as fh:
        if text is not None:
            fh.write(text)
        else:
            write_result(result, fmt, fh, data)
