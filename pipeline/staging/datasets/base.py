"""The small interface every raw dataset adapter implements (three methods, plain values).

Sources are frozen dataclasses of paths and numbers so they pickle to worker processes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import polars as pl

from pipeline.config import MapConfig
from pipeline.infra.partitions import RecordingInfo
from pipeline.maps.lanelet_map import LaneletMap, build_lanelet_map
from pipeline.maps.osm import read_osm, utm_projector


@dataclass(frozen=True)
class MapSource:
    """One location's Lanelet2 map and how its lat/lon become the location's metric frame."""

    dataset: str
    location: str
    path: Path
    utm_zone: int
    #: Metres subtracted after projection (inD: xUtmOrigin, yUtmOrigin); None: utm(origin_lonlat).
    offset_xy: tuple[float, float] | None = None
    origin_lonlat: tuple[float, float] = (0.0, 0.0)
    #: Other files the map's frame depends on (inD: the recordingMeta files giving the origin).
    depends_on: tuple[Path, ...] = ()

    def load(self, cfg: MapConfig) -> LaneletMap:
        projector = utm_projector(self.utm_zone, self.offset_xy, self.origin_lonlat)
        return build_lanelet_map(read_osm(self.path, projector), cfg)


@dataclass(frozen=True)
class RecordingSource(RecordingInfo):
    """One continuous recording: where its rows belong (RecordingInfo) and the files it is read from."""

    files: tuple[Path, ...]
    frame_rate: float
    #: Added to raw positions to reach the location's map frame (inD recordings whose UTM
    #: origin differs from the location's); zero otherwise.
    shift_xy: tuple[float, float] = (0.0, 0.0)


def raiser(exc: Exception) -> None:
    """The default of an adapter's ``skip``: bad metadata stops the run."""
    raise exc


#: What an adapter does with a recording whose metadata is bad: raise (the default) or report
#: and leave it out (``prepare --skip-bad``).
Skip = Callable[[Exception], None]


class RawDataset(Protocol):
    """What ``starnet prepare`` needs from a raw dataset layout."""

    name: str

    def maps(self) -> list[MapSource]:
        """Every location's map to stage."""
        ...

    def recordings(self) -> list[RecordingSource]:
        """Every recording to stage, with its split."""
        ...

    def read_tracks(self, rec: RecordingSource) -> pl.DataFrame:
        """One recording in the common 10 Hz schema (:data:`pipeline.staging.tracks.TRACK_SCHEMA`)."""
        ...
