"""The common staged track schema every dataset adapter produces (one row per agent per step).

Positions are in the location's metric map frame, on the 10 Hz grid ``time_s = step * 0.1``.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.config import STEPS_PER_SECOND
from pipeline.errors import InputError


class AgentClass(str, Enum):
    """Canonical agent classes; raw labels map onto these (see data/README.md)."""

    CAR = "car"
    TRUCK_BUS = "truck_bus"
    VAN = "van"
    MOTORCYCLE = "motorcycle"
    BICYCLE = "bicycle"
    PEDESTRIAN = "pedestrian"


#: Plausible ranges of raw values (a drone recording spans at most a few hundred metres around its
#: map origin; UTM origins reach 10,000 km; agents are millimetres to tens of metres long).
POSITION_BOUNDS = (-1e6, 1e6)  # m
SIZE_BOUNDS = (1e-3, 100.0)  # m, length and width
VELOCITY_BOUNDS = (-200.0, 200.0)  # m/s
VEHICLE_CLASSES = frozenset({AgentClass.CAR, AgentClass.TRUCK_BUS, AgentClass.VAN, AgentClass.MOTORCYCLE})

#: Raw labels of both datasets -> canonical class. INTERACTION's 'pedestrian/bicycle' does not
#: say which, and both are non-targets, so it becomes 'pedestrian'.
RAW_CLASS = {
    "car": AgentClass.CAR,
    "truck_bus": AgentClass.TRUCK_BUS,
    "truck": AgentClass.TRUCK_BUS,
    "bus": AgentClass.TRUCK_BUS,
    "van": AgentClass.VAN,
    "motorcycle": AgentClass.MOTORCYCLE,
    "bicycle": AgentClass.BICYCLE,
    "pedestrian": AgentClass.PEDESTRIAN,
    "pedestrian/bicycle": AgentClass.PEDESTRIAN,
}

#: Column -> dtype of the staged ``tracks`` table (dataset and location are hive partitions).
TRACK_SCHEMA: dict[str, pl.DataType] = {
    "recording": pl.String(),
    "track_id": pl.Int64(),
    "source_track_id": pl.String(),
    "agent_class": pl.String(),
    "is_vehicle": pl.Boolean(),
    "step": pl.Int32(),
    "time_s": pl.Float64(),
    "x": pl.Float64(),
    "y": pl.Float64(),
    "heading": pl.Float64(),
    "vx": pl.Float64(),
    "vy": pl.Float64(),
    "speed": pl.Float64(),
    "length": pl.Float64(),
    "width": pl.Float64(),
}


def canonical_classes(path: Path, raw: pl.Series) -> pl.Series:
    """Map raw class labels to canonical ones; an unknown label names its first line."""
    lowered = raw.str.strip_chars().str.to_lowercase()
    known = lowered.is_in(list(RAW_CLASS))
    if not known.all():
        i = int((~known).arg_true()[0])
        raise InputError(path, f"line {i + 2}: unknown agent class '{raw[i]}' (known: {', '.join(RAW_CLASS)})")
    return lowered.replace_strict({k: v.value for k, v in RAW_CLASS.items()}, return_dtype=pl.String)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def finish_tracks(df: pl.DataFrame, recording: str) -> pl.DataFrame:
    """Add derived columns and cast to :data:`TRACK_SCHEMA` in its column order.

    Expects at least track_id, source_track_id, agent_class, step, x, y, heading, vx, vy,
    length, width.
    """
    vehicle_values = [c.value for c in VEHICLE_CLASSES]
    out = df.with_columns(
        pl.lit(recording).alias("recording"),
        pl.col("agent_class").is_in(vehicle_values).alias("is_vehicle"),
        (pl.col("step").cast(pl.Float64) / STEPS_PER_SECOND).alias("time_s"),
        (pl.col("vx") ** 2 + pl.col("vy") ** 2).sqrt().alias("speed"),
    )
    return out.select([pl.col(c).cast(t) for c, t in TRACK_SCHEMA.items()])
