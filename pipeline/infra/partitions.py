"""Where the files of every staged table live: hive partitions, built and parsed here only.

    DATA/<table>/dataset=<dataset>/location=<location>/<name>.parquet               prepare's tables
    DATA/<table>/dataset=<dataset>/location=<location>/split=<split>/<name>.parquet  sample's tables
    DATA/predictions/run=<run>/dataset=<dataset>/location=<location>/<name>.parquet  predict's table

The ``key=value`` folder levels are what DuckDB's and polars' hive partitioning read back as
columns (``starnet query``, the sampler's recordings listing), so a file's partition is part of
its data: prepare's tables (tracks, polylines, lanelets, recordings) have no split level, since
a recording's split is a column of ``recordings``; sample's tables (samples, joint_samples) do,
so a split's shards are one glob.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import InputError

#: What a name that becomes a partition folder or a file name may not hold: "=" and "/" would
#: change what hive partitioning reads back, "[", "]", "*" and "?" what a glob matches, quotes
#: and control characters what SQL and a terminal show; a lone surrogate is a byte that was not
#: UTF-8 in the file system's name.
_UNSAFE = re.compile(r"[=/\\\[\]*?'\"\x00-\x1f\x7f\ud800-\udfff]")


def check_name(value: str, what: str) -> None:
    """Refuse, in one line, a dataset, location, recording or run name that cannot be a
    partition value as it is."""
    bad = _UNSAFE.search(value)
    if bad or not value or value in (".", ".."):
        shown = value.encode("utf-8", "backslashreplace").decode("ascii", "backslashreplace")
        char = f" holds {bad.group()!r}" if bad and not 0xD800 <= ord(bad.group()) <= 0xDFFF else (
            " is not valid UTF-8" if bad else " is empty")
        raise InputError(shown, f"this {what} name{char}, which cannot name a staged partition; rename it "
                                "(letters, digits, '_', '-', '.' and spaces are safe)")


def table_files(root: Path, table: str) -> list[Path]:
    """Every Parquet file of a table under ``root`` (listed here, so no path is read as a glob
    pattern: pass them to polars with ``glob=False``)."""
    folder = Path(root) / table
    return sorted(folder.rglob("*.parquet")) if folder.is_dir() else []

#: Tables that ``starnet prepare`` writes, and those ``starnet sample`` writes (split level).
STAGED_TABLES = ("tracks", "polylines", "lanelets", "recordings")
SAMPLE_TABLES = ("samples", "joint_samples")


@dataclass(frozen=True)
class Partition:
    """One partition folder of a table; ``split`` is None for prepare's tables."""

    table: str
    dataset: str
    location: str
    split: str | None = None
    run: str | None = None  # predictions: the trained run's name

    def __post_init__(self) -> None:
        for what, value in (("dataset", self.dataset), ("location", self.location), ("split", self.split),
                            ("run", self.run)):
            if value is not None and value != "*":  # "*": find()'s wildcard
                check_name(value, what)

    @property
    def folder(self) -> str:
        """The folder, relative to the data folder (POSIX separators, as manifests record it)."""
        levels = [self.table, *([f"run={self.run}"] if self.run is not None else []), f"dataset={self.dataset}",
                  f"location={self.location}"]
        if self.split is not None:
            levels.append(f"split={self.split}")
        return "/".join(levels)

    def file(self, name: str) -> str:
        """The file ``name``.parquet of this partition, relative to the data folder."""
        if name != "*":
            check_name(name, "recording")
        return f"{self.folder}/{name}.parquet"

    @classmethod
    def of(cls, path: Path, root: Path) -> Partition:
        """The partition of a file under ``root`` (a staged table's file)."""
        table, *levels = Path(path).relative_to(root).parts[:-1]
        keys = dict(level.split("=", 1) for level in levels)
        return cls(table, keys["dataset"], keys["location"], keys.get("split"), keys.get("run"))


@dataclass(frozen=True)
class RecordingInfo:
    """Which recording a row comes from and where it belongs: the partition keys and the
    recording's name (its files' name in every table's partition)."""

    dataset: str
    location: str
    recording: str
    split: str


def find(root: Path, table: str, dataset: str = "*", location: str = "*", split: str = "*", name: str = "*"
         ) -> list[Path]:
    """The table's files under ``root`` that match (glob patterns; ``split`` only for sample's tables)."""
    part = Partition(table, dataset, location, split if table in SAMPLE_TABLES else None)
    return sorted(Path(root).glob(part.file(name)))
