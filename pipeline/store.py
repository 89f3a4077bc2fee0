"""Atomic Parquet writes and the manifest that makes reruns cheap and interruptions harmless.

Every output is written to a hidden temporary name beside its target and renamed into place,
so a killed process never leaves a half-written table. The manifest (``_manifest.json``)
records, per output, the config hash and the fingerprints of the inputs it came from; an
output is current when both match.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

MANIFEST = "_manifest.json"
_TMP_PREFIX = ".tmp-"


def fingerprint(path: Path) -> list[int]:
    """Size and modification time: what make uses; touching a file makes it stale."""
    st = Path(path).stat()
    return [st.st_size, st.st_mtime_ns]


def atomic_path(target: Path) -> Path:
    """A temporary sibling of ``target`` (same folder, so the rename is atomic)."""
    return target.with_name(f"{_TMP_PREFIX}{os.getpid()}-{target.name}.partial")


def write_parquet(table: pa.Table, target: Path, row_group_bytes: int) -> None:
    """Write ``table`` atomically with row groups of about ``row_group_bytes`` bytes."""
    target.parent.mkdir(parents=True, exist_ok=True)
    per_row = max(1, table.nbytes // max(1, table.num_rows))
    rows = max(1024, row_group_bytes // per_row)
    tmp = atomic_path(target)
    try:
        pq.write_table(table, tmp, row_group_size=rows, compression="zstd")
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(obj: Any, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = atomic_path(target)
    try:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str))
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def remove_stale_temporaries(root: Path) -> int:
    """Delete the temporary files and folders a killed run left behind (call under the folder's
    lock, pipeline.lock, so none is a live run's); returns how many."""
    n = 0
    if root.is_dir():
        for p in sorted(root.rglob(f"{_TMP_PREFIX}*"), reverse=True):  # deepest first
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            n += 1
    return n


class Manifest:
    """Output path (relative to the root) -> {config_hash, inputs, meta}."""

    def __init__(self, root: Path, name: str = MANIFEST) -> None:
        self.root = Path(root)
        self.path = self.root / name
        self.entries: dict[str, dict[str, Any]] = {}
        if self.path.is_file():
            try:
                self.entries = json.loads(self.path.read_text()).get("entries", {})
            except (json.JSONDecodeError, AttributeError):
                self.entries = {}

    def is_current(self, output: str, config_hash: str, inputs: list[Path], empty_ok: bool = False) -> bool:
        """Recorded with this config from these inputs, and on disk (or recorded as empty, when
        ``empty_ok``: a job that had nothing to write)."""
        entry = self.entries.get(output)
        return (
            entry is not None
            and entry["config_hash"] == config_hash
            and entry["inputs"] == {str(p): fingerprint(p) for p in inputs}
            and ((self.root / output).is_file() or (empty_ok and entry["meta"].get("rows", 1) == 0))
        )

    def record(self, output: str, config_hash: str, inputs: list[Path], meta: dict[str, Any] | None = None) -> None:
        self.entries[output] = {
            "config_hash": config_hash,
            "inputs": {str(p): fingerprint(p) for p in inputs},
            "meta": meta or {},
        }

    def forget(self, output: str) -> None:
        self.entries.pop(output, None)

    def save(self) -> None:
        write_json({"version": 1, "entries": self.entries}, self.path)
