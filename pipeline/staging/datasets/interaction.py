"""INTERACTION (DR v1.x release layout): ``maps/<scenario>.osm`` and
``recorded_trackfiles/<scenario>/{vehicle,pedestrian}_tracks_NNN.csv``.

A recording is one NNN: its vehicle file plus the pedestrian file of the same number when
present. 10 Hz natively, so ``step = frame_id`` (timestamp_ms must equal 100 * frame_id).
Map frame: UTM zone 31 minus utm(0, 0), as the official tools do.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.errors import InputError
from pipeline.maps.osm import utm_zone
from pipeline.staging.csvread import check_file, check_track_rows, read_typed_csv
from pipeline.staging.datasets.base import MapSource, RecordingSource, Skip, raiser
from pipeline.staging.tracks import POSITION_BOUNDS, SIZE_BOUNDS, VELOCITY_BOUNDS, canonical_classes, finish_tracks

NAME = "interaction"
_FILE = re.compile(r"^(vehicle|pedestrian)_tracks_(\d+)$")
#: Offset of pedestrian track ids ("P12" -> 1_000_012) so they never collide with vehicles.
PEDESTRIAN_ID_OFFSET = 1_000_000

VEHICLE_SCHEMA = {
    "track_id": pl.Int64, "frame_id": pl.Int64, "timestamp_ms": pl.Int64, "agent_type": pl.String,
    "x": pl.Float64, "y": pl.Float64, "vx": pl.Float64, "vy": pl.Float64,
    "psi_rad": pl.Float64, "length": pl.Float64, "width": pl.Float64,
}
PEDESTRIAN_SCHEMA = {
    "track_id": pl.String, "frame_id": pl.Int64, "timestamp_ms": pl.Int64, "agent_type": pl.String,
    "x": pl.Float64, "y": pl.Float64, "vx": pl.Float64, "vy": pl.Float64,
}


def parse_validation_list(path: Path) -> dict[str, set[str]]:
    """Scenario -> file stems named in the official validation list (trailing spaces occur)."""
    out: dict[str, set[str]] = {}
    scenario: str | None = None
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        item = line.strip()
        if not item:
            continue
        if _FILE.match(item):
            if scenario is None:
                raise InputError(path, f"file '{item}' listed before any scenario name")
            out[scenario].add(item)
        else:
            scenario = item
            out.setdefault(scenario, set())
    return out


class InteractionDataset:
    """Adapter for one INTERACTION release folder."""

    name = NAME

    def __init__(self, raw: Path, warn: Callable[[str], None] = lambda _m: None, skip: Skip | None = None) -> None:
        self.raw = Path(raw)
        self.warn = warn
        self.skip = skip or raiser
        self.tracks_dir = self.raw / "recorded_trackfiles"
        self.maps_dir = self.raw / "maps"
        if not self.tracks_dir.is_dir() or not self.maps_dir.is_dir():
            raise InputError(self.raw, "not an INTERACTION release: expected maps/ and recorded_trackfiles/")

    def maps(self) -> list[MapSource]:
        paths = sorted(self.maps_dir.glob("*.osm"))
        if not paths:
            raise InputError(self.maps_dir, "no .osm maps")
        return [MapSource(NAME, p.stem, p, utm_zone(0.0), None, (0.0, 0.0)) for p in paths]

    def _validation(self) -> dict[str, set[str]]:
        lists = sorted(self.tracks_dir.glob("validation*.txt")) + sorted(self.raw.glob("validation*.txt"))
        if not lists:
            self.warn(f"{self.tracks_dir}: no validation list found; every recording is 'train'")
            return {}
        return parse_validation_list(lists[0])

    def recordings(self) -> list[RecordingSource]:
        val = self._validation()
        scenarios = sorted(d for d in self.tracks_dir.iterdir() if d.is_dir())
        present = {d.name for d in scenarios}
        for name in sorted(set(val) - present):
            self.warn(f"validation list names scenario {name}, which is not present: skipped")
        out: list[RecordingSource] = []
        for sdir in scenarios:
            if not (self.maps_dir / f"{sdir.name}.osm").is_file():
                self.skip(InputError(sdir, f"no map maps/{sdir.name}.osm for this scenario"))
                continue
            numbers = sorted({m.group(2) for p in sdir.glob("*.csv") if (m := _FILE.match(p.stem))})
            for stem in sorted(val.get(sdir.name, set())):
                if stem.split("_")[-1] not in numbers:
                    self.warn(f"validation list names {sdir.name}/{stem}, which is not present: skipped")
            val_numbers = {s.split("_")[-1] for s in val.get(sdir.name, set())}
            for num in numbers:
                vehicle = sdir / f"vehicle_tracks_{num}.csv"
                ped = sdir / f"pedestrian_tracks_{num}.csv"
                if not os.path.lexists(vehicle):
                    raise InputError(ped, "has no vehicle_tracks file beside it")
                check_file(vehicle)  # a folder, FIFO or dangling link of that name
                files = (vehicle,)
                if os.path.lexists(ped):
                    check_file(ped)
                    files += (ped,)
                split = "val" if num in val_numbers else "train"
                out.append(RecordingSource(NAME, sdir.name, num, split, files, 10.0))
        if not out:
            raise InputError(self.tracks_dir, "no vehicle_tracks_*.csv recordings")
        return out

    @staticmethod
    def read_tracks(rec: RecordingSource) -> pl.DataFrame:
        parts = [InteractionDataset._read(rec.files[0], VEHICLE_SCHEMA)]
        if len(rec.files) > 1:
            parts.append(InteractionDataset._read(rec.files[1], PEDESTRIAN_SCHEMA))
        return finish_tracks(pl.concat(parts, how="diagonal_relaxed"), rec.recording)

    @staticmethod
    def _read(path: Path, schema: dict) -> pl.DataFrame:
        pedestrian = "psi_rad" not in schema
        bounds = {"x": POSITION_BOUNDS, "y": POSITION_BOUNDS, "vx": VELOCITY_BOUNDS, "vy": VELOCITY_BOUNDS}
        if not pedestrian:
            bounds |= {"length": SIZE_BOUNDS, "width": SIZE_BOUNDS}
        df = read_typed_csv(path, schema, bounds)
        if pedestrian:
            digits = df["track_id"].str.extract(r"^\D*(\d+)$")
            if digits.null_count():
                i = int(digits.is_null().arg_true()[0])
                raise InputError(path, f"line {i + 2}: track_id '{df['track_id'][i]}' has no number")
            numeric = digits.cast(pl.Int64) + PEDESTRIAN_ID_OFFSET
        else:
            numeric = df["track_id"]
        check_track_rows(path, numeric.to_numpy(), df["frame_id"].to_numpy())
        bad_ts = (df["timestamp_ms"] != df["frame_id"] * 100).arg_true()
        if len(bad_ts):
            i = int(bad_ts[0])
            raise InputError(path, f"line {i + 2}: timestamp_ms {df['timestamp_ms'][i]} != 100 * frame_id")
        out = df.with_columns(
            numeric.alias("track_id"),
            df["track_id"].cast(pl.String).alias("source_track_id"),
            canonical_classes(path, df["agent_type"]).alias("agent_class"),
            pl.col("frame_id").alias("step"),
        )
        if pedestrian:
            heading = np.arctan2(df["vy"].to_numpy(), df["vx"].to_numpy())
            out = out.with_columns(
                pl.Series("heading", heading),
                pl.lit(None, pl.Float64).alias("length"),
                pl.lit(None, pl.Float64).alias("width"),
            )
        else:
            out = out.rename({"psi_rad": "heading"})
        return out
