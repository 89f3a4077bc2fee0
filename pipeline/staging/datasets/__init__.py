"""Raw dataset adapters, one module per release layout, behind :class:`base.RawDataset`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import polars as pl

from pipeline.config import PrepareConfig
from pipeline.errors import InputError
from pipeline.staging.datasets.base import RawDataset, RecordingSource
from pipeline.staging.datasets.ind import InDDataset
from pipeline.staging.datasets.interaction import InteractionDataset

#: CLI name (lower case) -> canonical dataset name.
DATASETS = {"interaction": "interaction", "ind": "inD"}


def open_dataset(name: str, raw: Path, cfg: PrepareConfig, warn: Callable[[str], None],
                 skip: Callable[[InputError], None] | None = None) -> RawDataset:
    """The adapter for ``name`` ('interaction' or 'inD', any case) over the folder ``raw``. With
    ``skip`` (``--skip-bad``), a recording whose metadata is bad is handed to it and left out;
    without, it raises."""
    key = name.lower()
    if key not in DATASETS:
        raise InputError(name, f"unknown dataset (known: {', '.join(DATASETS.values())})")
    if not Path(raw).is_dir():
        raise InputError(raw, "raw data folder not found")
    if key == "interaction":
        return InteractionDataset(raw, warn, skip)
    return InDDataset(raw, cfg, warn, skip)


def read_recording(rec: RecordingSource) -> pl.DataFrame:
    """One recording's tracks in the common schema, by the adapter of its dataset."""
    reader = InteractionDataset if rec.dataset == InteractionDataset.name else InDDataset
    return reader.read_tracks(rec)
