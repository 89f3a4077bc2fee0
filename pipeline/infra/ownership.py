"""Which command owns a folder, so that no command writes inside another's (docs/reliability.md,
"Who owns a folder").

A staged data folder belongs to prepare and sample (its tables, shards and stores, which a
rerun replaces or prunes), a predictions folder to predict, a run folder to fit, and a raw
release to whoever recorded it. Each is recognised by the files its owner writes first, so a
folder made by another checkout or an older run is recognised as well.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import InputError


@dataclass(frozen=True)
class Owned:
    """A folder and what it is, as a user would name it."""

    folder: Path
    kind: str  # "staged", "predictions", "run" or "raw"

    def described(self) -> str:
        return {"staged": "a staged data folder (prepare and sample write there)",
                "predictions": "a predictions folder (predict writes there)",
                "run": "a run folder (fit writes there)",
                "raw": "a raw recordings folder (the release prepare reads)"}[self.kind]


def folder_kind(folder: Path) -> str | None:
    """What ``folder`` is, by the files its owner writes (None: nobody's)."""
    if not folder.is_dir():
        return None
    if (folder / "_manifest.json").is_file() or (folder / "_samples_manifest.json").is_file():
        return "staged"
    if (folder / "_predictions_manifest.json").is_file():
        return "predictions"
    if (folder / "config.json").is_file() and any((folder / n).is_file() for n in ("last.pt", "best.pt",
                                                                                    "metrics.csv")):
        return "run"
    if (folder / "recorded_trackfiles").is_dir() or any((folder / "data").glob("*_recordingMeta.csv")):
        return "raw"
    return None


def owner(path: Path) -> Owned | None:
    """The nearest folder at or above ``path`` that a command owns."""
    path = Path(path).resolve()
    for folder in (path, *path.parents):
        kind = folder_kind(folder)
        if kind is not None:
            return Owned(folder, kind)
    return None


def check_output(out: Path, option: str, own_kind: str | None = None, inputs: tuple[Path, ...] = ()) -> None:
    """Refuse, in one line, an output ``out`` (named by ``option``) that lies inside one of the
    folders the command reads (``inputs``) or inside a folder another command owns. ``own_kind``:
    the kind of folder this command writes itself (fit into a run folder, prepare into a
    staged one), accepted where ``out`` is such a folder."""
    target = Path(out).resolve()
    for folder in inputs:
        source = Path(folder).resolve()
        if target == source or source in target.parents:
            raise InputError(out, f"{option} lies inside {folder}, which this command reads; write outside it")
    found = owner(target)
    if found is None or (found.kind == own_kind and found.folder == target):
        return
    raise InputError(out, f"{option} lies inside {found.folder}, {found.described()}; write outside it")
