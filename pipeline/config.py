"""Typed configuration of every pipeline stage, and the hash that marks outputs as current.

One frozen dataclass per stage; the manifest stores ``config_hash(cfg)`` next to each output so
a changed setting makes exactly the affected outputs stale.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

#: Bumped whenever the layout or meaning of a staged table changes, so old outputs go stale.
STAGED_SCHEMA_VERSION = 1

#: The common time grid (docs/design.md §2): every table is on t = step * DT seconds.
DT = 0.1
#: 1 / DT as an exact integer (divide by it to get clean decimal times).
STEPS_PER_SECOND = 10


@dataclass(frozen=True)
class MapConfig:
    """How Lanelet2 maps become lanelets and polylines (docs/design.md §3-4)."""

    #: Lanelet subtypes a vehicle may drive on (a lanelet without subtype counts as ``road``).
    drivable_subtypes: tuple[str, ...] = (
        "road", "highway", "bus_lane", "play_street", "emergency_lane", "exit",
    )
    #: Linestring ``type`` tags that are physical road boundaries.
    boundary_types: tuple[str, ...] = (
        "curbstone", "road_border", "guard_rail", "fence", "wall", "curb", "barrier", "jersey_barrier",
    )


@dataclass(frozen=True)
class PrepareConfig:
    """Settings of ``starnet prepare`` that change staged outputs."""

    map: MapConfig = field(default_factory=MapConfig)
    #: inD splits by recording id: ``recordingId % len(cycle)`` indexes this cycle
    #: (docs/design.md §7).
    ind_split_cycle: tuple[str, ...] = ("train", "val", "train", "test", "train")
    #: Target size of a Parquet row group, bytes (docs/design.md §6: size by bytes, not rows).
    row_group_bytes: int = 32 * 1024 * 1024


def config_hash(cfg: object, schema_version: int = STAGED_SCHEMA_VERSION) -> str:
    """A short stable hash of a config dataclass (and the table schema version)."""
    payload = {"schema_version": schema_version, "config": dataclasses.asdict(cfg)}  # type: ignore[arg-type]
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


#: Bumped whenever the layout or meaning of a sample table changes.
SAMPLE_SCHEMA_VERSION = 3


@dataclass(frozen=True)
class SampleConfig:
    """Settings of ``starnet sample`` (docs/design.md §2, §3, §5): windows, agents, map vectors,
    joint sets."""

    history: int = 25  # past steps including the current one
    future: int = 30
    stride: int = 15  # steps between window starts, from the recording's first step
    max_agents: int = 32  # N: the target plus up to N-1 neighbours
    agent_radius_m: float = 50.0
    vector_length_m: float = 2.0
    chunk_vectors: int = 10  # L: vectors per polyline chunk
    max_chunks: int = 64  # Q
    map_radius_m: float = 50.0  # math.inf: unlimited field of view
    joint_distance_m: float = 20.0
    joint_max_agents: int = 8  # K_max
    row_group_bytes: int = 32 * 1024 * 1024

    @property
    def window(self) -> int:
        return self.history + self.future
