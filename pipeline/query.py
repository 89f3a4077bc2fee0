"""DuckDB over the staged Parquet: one view per table, named as in DESIGN 6.

Views read hive partitions (dataset, location, split) from the folder names. Map tables belong
to a location, not a recording; their views add a NULL ``recording`` column so that every view
has dataset, location and recording.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import polars as pl

from pipeline.errors import InputError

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


def connect(data: Path, unsafe: bool = False) -> duckdb.DuckDBPyConnection:
    """An in-memory DuckDB with a view for every table present under ``data``. Unless ``unsafe``,
    the connection reads files under ``data`` only, installs and loads no extensions, and its
    settings are locked (a query cannot lift them)."""
    data = Path(data)
    if not data.is_dir():
        raise InputError(data, "data folder not found")
    con = duckdb.connect()
    found = 0
    for view, (folder, per_location) in TABLES.items():
        files = sorted((data / folder).rglob("*.parquet")) if (data / folder).is_dir() else []
        if not files:
            continue
        found += 1
        pattern = (data / folder).as_posix() + "/**/*.parquet"
        extra = ", NULL::VARCHAR AS recording" if per_location else ""
        con.execute(
            f"CREATE VIEW {view} AS SELECT *{extra} FROM read_parquet('{pattern}', "
            f"hive_partitioning = true, union_by_name = true)"
        )
    if not found:
        raise InputError(data, "no staged tables here (run 'starnet prepare' first)")
    if not unsafe:
        root = data.resolve().as_posix().rstrip("/") + "/"
        for setting in (f"allowed_directories = ['{_quoted(root)}']", "enable_external_access = false",
                        "autoinstall_known_extensions = false", "autoload_known_extensions = false",
                        "lock_configuration = true"):
            con.execute(f"SET {setting}")
    return con


def _quoted(text: str) -> str:
    """``text`` inside a single-quoted SQL string literal."""
    return text.replace("'", "''")


def run_query(data: Path, sql: str, unsafe: bool = False) -> pl.DataFrame:
    """The result of ``sql`` over the views of ``data`` (empty for a statement without one).
    Unless ``unsafe``, only SELECT (and EXPLAIN) statements run: no COPY, ATTACH, INSTALL, SET,
    CREATE, INSERT, ... Every DuckDB error, at planning or while the rows are read, is one line.

    >>> df = starnet.query(data, "SELECT split, count(*) AS n FROM samples GROUP BY split ORDER BY split")
    >>> df["split"].to_list()
    ['train', 'val']
    """
    con = connect(data, unsafe)
    try:
        if not unsafe:
            for statement in duckdb.extract_statements(sql):
                if statement.type not in READ_ONLY:
                    words = statement.query.split()
                    kind = words[0].upper() if words else statement.type.name
                    raise InputError("query", f"{kind} statements are refused: a query only reads "
                                     "(--unsafe lifts this)")
        result = con.sql(sql)
        return result.pl() if result is not None else pl.DataFrame()
    except duckdb.Error as exc:
        raise InputError("query", str(exc).splitlines()[0]) from None
