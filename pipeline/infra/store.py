"""Atomic Parquet writes and the manifest that makes reruns cheap and interruptions harmless.

Every output is written to a hidden temporary name beside its target and renamed into place,
so a killed process never leaves a half-written table. The manifest (``_manifest.json``)
records, per output, the config hash, the source's settings and the content of the inputs it
came from; an output is current when all match. A run writes into a staging area and lands its
outputs together (:class:`StagingArea`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

MANIFEST = "_manifest.json"
_TMP_PREFIX = ".tmp-"


def atomic_path(target: Path) -> Path:
    """A temporary sibling of ``target`` (same folder, so the rename is atomic)."""
    return target.with_name(f"{_TMP_PREFIX}{os.getpid()}-{target.name}.partial")


@contextmanager
def written_atomically(target: Path) -> Iterator[Path]:
    """A temporary sibling of ``target`` to write, renamed onto it when the block ends; a failed
    write (a full disk) is an OSError naming ``target``, and leaves ``target`` as it was."""
    target = Path(target)
    tmp = atomic_path(target)
    try:
        try:
            yield tmp
        except OSError as err:
            raise named_os_error(err, target) from None
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def named_os_error(err: OSError, target: Path) -> OSError:
    """``err`` naming ``target``; its errno read from the message where a library left it out
    (polars and pyarrow say "(os error 28)" or "[errno 28]")."""
    code = err.errno
    if code is None:
        found = re.search(r"(?:os error|errno) (\d+)", str(err), re.IGNORECASE)
        code = int(found.group(1)) if found else None
    return OSError(code, os.strerror(code) if code else str(err), str(target))


def write_bytes_atomically(target: Path, data: bytes) -> None:
    """``data`` to ``target`` through a temporary sibling and a rename; a failed write (a full
    disk) is an OSError naming ``target`` and leaves the old file as it was."""
    with written_atomically(target) as tmp, tmp.open("wb") as fh:
        fh.write(data)


def write_parquet(table: pa.Table, target: Path, row_group_bytes: int) -> None:
    """Write ``table`` atomically with row groups of about ``row_group_bytes`` bytes."""
    target.parent.mkdir(parents=True, exist_ok=True)
    per_row = max(1, table.nbytes // max(1, table.num_rows))
    rows = max(1024, row_group_bytes // per_row)
    with written_atomically(target) as tmp:
        pq.write_table(table, tmp, row_group_size=rows, compression="zstd")


def write_json(obj: Any, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = atomic_path(target)
    try:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str))
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def sweep_dead_temporaries(target: Path) -> int:
    """Delete the temporaries of ``target`` (:func:`atomic_path`'s names) whose writer process is
    gone: what a kill -9 of a single-file writer (animate, export, query --output) leaves. Called
    by each such writer before it writes, without a folder lock (a simulate output folder's
    temporary is a folder); returns how many."""
    target = Path(target)
    n = 0
    if not target.parent.is_dir():
        return 0
    for p in target.parent.glob(f"{_TMP_PREFIX}*-{glob_escape(target.name)}*"):
        pid = p.name[len(_TMP_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            _remove(p)
            n += 1
    return n


def _remove(path: Path) -> None:
    """A temporary file or folder, gone."""
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def glob_escape(text: str) -> str:
    """``text`` matched literally by a glob pattern (``[``, ``*`` and ``?`` are data in a path)."""
    return "".join(f"[{c}]" if c in "[]*?" else c for c in text)


class OutputFile:
    """A binary file opened for writing whose failed writes (a full disk) are OSErrors naming it."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self._fh = self.path.open("wb")
        except OSError as err:
            raise named_os_error(err, self.path) from None

    def write(self, data: bytes) -> int:
        try:
            return self._fh.write(data)
        except OSError as err:
            raise named_os_error(err, self.path) from None

    def close(self) -> None:
        try:
            self._fh.close()
        except OSError as err:
            raise named_os_error(err, self.path) from None


def remove_stale_temporaries(root: Path) -> int:
    """Delete the temporary files and folders a killed run left behind (call under the folder's
    lock, pipeline.infra.lock, so none is a live run's); returns how many."""
    n = 0
    if root.is_dir():
        for p in sorted(root.rglob(f"{_TMP_PREFIX}*"), reverse=True):  # deepest first
            _remove(p)
            n += 1
    return n


@dataclass(frozen=True)
class Inputs:
    """The files an output is made from, named relative to ``root`` (the raw folder for prepare,
    the staged folder for sample), so a manifest does not depend on how a path is spelled or
    where the folder lies."""

    root: Path
    paths: tuple[Path, ...]

    def names(self) -> list[str]:
        root = self.root.resolve()
        out = []
        for p in self.paths:
            p = Path(p).resolve()
            out.append(p.relative_to(root).as_posix() if p.is_relative_to(root) else p.as_posix())
        return out


def stamp_files(inputs: Inputs, combined: Any = None) -> dict[str, list]:
    """Each input's [size, mtime_ns, sha256], read now (in the worker that stages from them, so the
    hashing runs in parallel and stamps the content the job is about to read). ``combined`` (a
    hashlib object), when given, is fed every input's bytes in order in the same read."""
    out = {}
    for name, path in zip(inputs.names(), inputs.paths, strict=True):
        st = Path(path).stat()
        out[name] = [st.st_size, st.st_mtime_ns, _sha256(path, combined)]
    return out


def _sha256(path: Path, also: Any = None) -> str:
    """The file's sha256 (and its bytes fed to ``also``, a hashlib object, when given)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        while chunk := fh.read(1 << 22):
            h.update(chunk)
            if also is not None:
                also.update(chunk)
    return h.hexdigest()


class Manifest:
    """Output path (relative to the root) -> {config_hash, source, inputs, meta}.

    An output is current when it was made with this config hash, from a source with these
    settings (``source``: what decides the output besides its files, e.g. a recording's split),
    and from inputs of this content: each input is stamped [size, mtime_ns, sha256]; a matching
    size and mtime is trusted (what make does), otherwise the content decides, so a touched but
    unchanged file, a moved folder or another spelling of its path restage nothing.
    """

    VERSION = 2

    def __init__(self, root: Path, name: str = MANIFEST) -> None:
        self.root = Path(root)
        self.path = self.root / name
        self.entries: dict[str, dict[str, Any]] = {}
        self._hashes: dict[tuple[str, int, int], str] = {}
        #: The file is a manifest of an older starnet (its outputs are redone, never trusted).
        self.outdated = False
        if self.path.is_file():
            try:
                saved = json.loads(self.path.read_text())
                self.outdated = saved.get("version") != self.VERSION
                if not self.outdated:
                    self.entries = saved.get("entries", {})
            except (json.JSONDecodeError, AttributeError):
                self.entries = {}

    def stamps(self, inputs: Inputs) -> dict[str, list]:
        """Each input's [size, mtime_ns, sha256], hashing only files whose size or mtime differ from
        every stamp already recorded for them."""
        known = {name: stamp for e in self.entries.values() for name, stamp in e["inputs"].items()}
        out = {}
        for name, path in zip(inputs.names(), inputs.paths, strict=True):
            st = Path(path).stat()
            old = known.get(name)
            if old is not None and old[:2] == [st.st_size, st.st_mtime_ns]:
                sha = old[2]
            else:
                memo = (name, st.st_size, st.st_mtime_ns)
                sha = self._hashes.get(memo) or self._hashes.setdefault(memo, _sha256(path))
            out[name] = [st.st_size, st.st_mtime_ns, sha]
        return out

    def is_current(self, output: str, config_hash: str, inputs: Inputs, source: str = "",
                   empty_ok: bool = False) -> bool:
        """Recorded with this config and source from inputs of this content, and on disk (or
        recorded as empty, when ``empty_ok``: a job that had nothing to write)."""
        entry = self.entries.get(output)
        if entry is None or entry["config_hash"] != config_hash or entry.get("source", "") != source:
            return False
        if not ((self.root / output).is_file() or (empty_ok and entry["meta"].get("rows", 1) == 0)):
            return False
        stamps = self.stamps(inputs)
        if {k: v[2] for k, v in stamps.items()} != {k: v[2] for k, v in entry["inputs"].items()}:
            return False
        entry["inputs"] = stamps  # same content: remember the new mtimes, so the next run hashes nothing
        return True

    def record(self, output: str, config_hash: str, stamps: dict[str, list], source: str = "",
               meta: dict[str, Any] | None = None) -> None:
        """``output`` made with this config and source from inputs of these ``stamps`` (taken before
        the job ran, so an edit during the job makes it stale)."""
        self.entries[output] = {"config_hash": config_hash, "source": source, "inputs": stamps, "meta": meta or {}}

    def forget(self, output: str) -> None:
        self.entries.pop(output, None)

    def save(self) -> None:
        write_json({"version": self.VERSION, "entries": self.entries}, self.path)


class StagingArea:
    """One run's outputs, written under ROOT/.staging/ and moved into place together by
    :meth:`land`, so a run that fails changes no staged output (``discard``), and a killed run's
    finished outputs are kept there for the next run to adopt (its manifest, ``.staging/NAME``,
    records them as the main manifest would)."""

    FOLDER = ".staging"

    def __init__(self, root: Path, manifest_name: str) -> None:
        self.root = Path(root)
        self.folder = self.root / self.FOLDER
        self.manifest = Manifest(self.folder, manifest_name)

    def path(self, output: str) -> Path:
        return self.folder / output

    def land(self, main: Manifest, outputs: list[str], derived: tuple[str, ...] = ()) -> None:
        """Move ``outputs`` into place (an output whose staged file is absent was recorded empty:
        its old file is removed) and merge their entries into ``main``; the caller saves ``main``.
        ``derived`` files (tables made from other outputs, not in the manifest) move too. A kill
        in between leaves every moved output stale in ``main``, so it is redone."""
        for name in derived:
            target = self.root / name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.path(name), target)
        for output in outputs:
            staged, target = self.path(output), self.root / output
            if staged.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(staged, target)
            else:
                target.unlink(missing_ok=True)
            main.entries[output] = self.manifest.entries[output]

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
