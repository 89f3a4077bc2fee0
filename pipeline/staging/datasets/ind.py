"""inD (official release layout): ``data/XX_tracks.csv``, ``XX_tracksMeta.csv``,
``XX_recordingMeta.csv`` and ``maps/lanelets/0N_<name>/locationN.osm``.

25 Hz -> 10 Hz by interpolation (pipeline.staging.resample). Heading degrees -> radians. The map frame
of a location is UTM zone 32N minus the (xUtmOrigin, yUtmOrigin) of its lowest-numbered
recording; a recording with another origin is shifted into that frame. The location is named
by its map folder (e.g. ``01_bendplatz``). Splits by recording id (``PrepareConfig``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.config import PrepareConfig
from pipeline.errors import InputError
from pipeline.staging.csvread import check_track_rows, check_unique, file_problem, read_typed_csv
from pipeline.staging.datasets.base import MapSource, RecordingSource, Skip, raiser
from pipeline.staging.resample import resample_tracks
from pipeline.staging.tracks import POSITION_BOUNDS, SIZE_BOUNDS, VELOCITY_BOUNDS, canonical_classes, finish_tracks

NAME = "inD"
UTM_ZONE = 32


@dataclass(frozen=True)
class IndLocation:
    """Constants of one real inD location, as its recordingMeta files state them."""

    x_utm_origin: float
    y_utm_origin: float
    ortho_px_to_meter: float


#: The four locations of the real inD release (locationId -> constants): what ``starnet simulate``
#: writes for a recording on a real inD map, and what the tests check staged real maps against.
LOCATIONS = {
    1: IndLocation(293487.1224, 5629711.58163, 0.00814636091724916),
    2: IndLocation(295620.9575, 5628102.04258, 0.00814636091724502),
    3: IndLocation(300127.0853, 5629091.0587, 0.00814635379575616),
    4: IndLocation(297631.3187, 5629917.34465, 0.0126999352667008),
}

TRACKS_SCHEMA = {
    "recordingId": pl.Int64, "trackId": pl.Int64, "frame": pl.Int64,
    "xCenter": pl.Float64, "yCenter": pl.Float64, "heading": pl.Float64,
    "width": pl.Float64, "length": pl.Float64, "xVelocity": pl.Float64, "yVelocity": pl.Float64,
}
TRACKS_META_SCHEMA = {"trackId": pl.Int64, "class": pl.String}
RECORDING_META_SCHEMA = {
    "recordingId": pl.Int64, "locationId": pl.Int64, "frameRate": pl.Float64,
    "xUtmOrigin": pl.Float64, "yUtmOrigin": pl.Float64,
}

TRACKS_BOUNDS = {"xCenter": POSITION_BOUNDS, "yCenter": POSITION_BOUNDS, "width": SIZE_BOUNDS, "length": SIZE_BOUNDS,
                 "xVelocity": VELOCITY_BOUNDS, "yVelocity": VELOCITY_BOUNDS}
#: inD records at 25 Hz; a rate outside this range is a broken file (1e-9 Hz would ask the
#: resampler for petabytes), and so is a UTM origin off the planet.
RECORDING_META_BOUNDS = {"frameRate": (1.0, 1000.0), "xUtmOrigin": (-1e7, 1e7), "yUtmOrigin": (-1e7, 1e7)}


class InDDataset:
    """Adapter for one inD release folder (or a simulated one in the same layout)."""

    name = NAME

    def __init__(self, raw: Path, cfg: PrepareConfig, warn: Callable[[str], None] = lambda _m: None,
                 skip: Skip | None = None) -> None:
        self.raw = Path(raw)
        self.cfg = cfg
        self.warn = warn
        self.skip = skip or raiser
        self.data_dir = self.raw / "data"
        self.maps_dir = self.raw / "maps" / "lanelets"
        if not self.data_dir.is_dir() or not self.maps_dir.is_dir():
            raise InputError(self.raw, "not an inD release: expected data/ and maps/lanelets/")
        self._metas = self._read_metas()

    def _read_metas(self) -> list[dict]:
        metas = []
        for path in sorted(self.data_dir.glob("*_recordingMeta.csv")):
            try:
                metas.append(self._read_meta(path))
            except InputError as exc:
                self.skip(exc)
        if not metas:
            raise InputError(self.data_dir, "no XX_recordingMeta.csv recordings")
        return metas

    def _read_meta(self, path: Path) -> dict:
        df = read_typed_csv(path, RECORDING_META_SCHEMA, RECORDING_META_BOUNDS)
        if df.height != 1:
            raise InputError(path, f"expected one data row, found {df.height}")
        row = df.row(0, named=True)
        maps = sorted(self.maps_dir.glob(f"*/location{row['locationId']}.osm"))
        if not maps:
            raise InputError(path, f"no map maps/lanelets/*/location{row['locationId']}.osm for this recording")
        row.update(prefix=path.name[: -len("_recordingMeta.csv")], map=maps[0], location=maps[0].parent.name)
        return row

    def _origins(self) -> dict[str, tuple[float, float]]:
        origins: dict[str, tuple[float, float]] = {}
        for m in sorted(self._metas, key=lambda r: r["recordingId"]):
            origins.setdefault(m["location"], (m["xUtmOrigin"], m["yUtmOrigin"]))
        return origins

    def maps(self) -> list[MapSource]:
        origins = self._origins()
        paths = {m["location"]: m["map"] for m in self._metas}
        metas = {loc: tuple(self.data_dir / f"{m['prefix']}_recordingMeta.csv" for m in self._metas
                            if m["location"] == loc) for loc in paths}
        return [MapSource(NAME, loc, paths[loc], UTM_ZONE, origins[loc], depends_on=metas[loc])
                for loc in sorted(paths)]

    def recordings(self) -> list[RecordingSource]:
        origins = self._origins()
        cycle = self.cfg.ind_split_cycle
        out = []
        for m in self._metas:
            files = tuple(self.data_dir / f"{m['prefix']}_{kind}.csv" for kind in ("tracks", "tracksMeta"))
            absent = [f for f in files if not os.path.lexists(f)]
            if absent:
                self.skip(InputError(absent[0], f"missing (recording {m['prefix']} has a recordingMeta file)"))
                continue
            unreadable = [(f, file_problem(f)) for f in files if file_problem(f)]
            if unreadable:
                self.skip(InputError(*unreadable[0]))
                continue
            files += (self.data_dir / f"{m['prefix']}_recordingMeta.csv",)
            ox, oy = origins[m["location"]]
            shift = (m["xUtmOrigin"] - ox, m["yUtmOrigin"] - oy)
            split = cycle[m["recordingId"] % len(cycle)]
            out.append(RecordingSource(NAME, m["location"], m["prefix"], split, files, m["frameRate"], shift))
        return out

    @staticmethod
    def read_tracks(rec: RecordingSource) -> pl.DataFrame:
        tracks_path, meta_path, _ = rec.files
        df = read_typed_csv(tracks_path, TRACKS_SCHEMA, TRACKS_BOUNDS)
        track = df["trackId"].to_numpy()
        check_track_rows(tracks_path, track, df["frame"].to_numpy())
        meta = read_typed_csv(meta_path, TRACKS_META_SCHEMA)
        check_unique(meta_path, meta, "trackId")
        classes = canonical_classes(meta_path, meta["class"])
        class_of = dict(zip(meta["trackId"].to_list(), classes.to_list(), strict=True))
        missing = sorted(set(np.unique(track).tolist()) - set(class_of))
        if missing:
            raise InputError(meta_path, f"no row for track {missing[0]} of {tracks_path.name}")
        cols = {
            "x": df["xCenter"].to_numpy() + rec.shift_xy[0],
            "y": df["yCenter"].to_numpy() + rec.shift_xy[1],
            "heading": np.deg2rad(df["heading"].to_numpy()),
            "vx": df["xVelocity"].to_numpy(), "vy": df["yVelocity"].to_numpy(),
            "length": df["length"].to_numpy(), "width": df["width"].to_numpy(),
        }
        tid, step, res = resample_tracks(track, df["frame"].to_numpy(), rec.frame_rate, cols, ("heading",))
        out = pl.DataFrame({"track_id": tid, "step": step, **res}).with_columns(
            pl.col("track_id").cast(pl.String).alias("source_track_id"),
            pl.col("track_id").replace_strict(class_of, return_dtype=pl.String).alias("agent_class"),
        )
        return finish_tracks(out, rec.recording)

