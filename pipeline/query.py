"""DuckDB over the staged Parquet: one view per table, named as in DESIGN 6.

Views read hive partitions (dataset, location, split) from the folder names. Map tables belong
to a location, not a recording; their views add a NULL ``recording`` column so that every view
has dataset, location and recording.
"""

from __future__ import annotations

from pathlib import Path

import duckdb

from pipeline.errors import InputError

#: View name -> (folder under the data root, whether the table is per location only).
TABLES = {
    "recordings": ("recordings", False),
    "tracks": ("tracks", False),
    "polylines": ("polylines", True),
    "lanelets": ("lanelets", True),
    "samples": ("samples", False),
    "joint_samples": ("joint_samples", False),
}


def connect(data: Path) -> duckdb.DuckDBPyConnection:
    """An in-memory DuckDB with a view for every table present under ``data``."""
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
    return con


def run_query(data: Path, sql: str) -> duckdb.DuckDBPyRelation:
    con = connect(data)
    try:
        return con.sql(sql)
    except duckdb.Error as exc:
        raise InputError("query", str(exc).splitlines()[0]) from None
