"""Writing recordings in the official inD release format (the simulator's and tests' output).

Column for column as the release (``../shared/data/README.md``): tracks at the recording's
frame rate with heading in degrees in [0, 360), lon/lat velocities and accelerations,
trackLifetime; tracksMeta; recordingMeta with the UTM origin and orthoPxToMeter.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.infra.store import written_atomically

TRACK_COLUMNS = (
    "recordingId", "trackId", "frame", "trackLifetime", "xCenter", "yCenter", "heading", "width", "length",
    "xVelocity", "yVelocity", "xAcceleration", "yAcceleration", "lonVelocity", "latVelocity",
    "lonAcceleration", "latAcceleration",
)


@dataclass
class IndTrack:
    """One agent at the recording's frame rate; positions in the recording's UTM-offset frame."""

    track_id: int
    agent_class: str  # car, truck_bus, pedestrian, bicycle
    initial_frame: int
    x: np.ndarray
    y: np.ndarray
    heading_rad: np.ndarray
    length: float
    width: float
    #: Smoothed velocities as a tracker reports them; None: differentiated from x, y.
    vx: np.ndarray | None = None
    vy: np.ndarray | None = None


@dataclass(frozen=True)
class IndRecordingMeta:
    recording_id: int
    location_id: int
    x_utm_origin: float
    y_utm_origin: float
    ortho_px_to_meter: float
    frame_rate: float = 25.0
    speed_limit: float = 13.8889
    weekday: str = "monday"
    start_time: int = 8
    lat_location: float = 50.78
    lon_location: float = 6.10


def _derivative(v: np.ndarray, fps: float) -> np.ndarray:
    return np.gradient(v, 1.0 / fps) if len(v) > 1 else np.zeros_like(v)


def write_ind_recording(data_dir: Path, meta: IndRecordingMeta, tracks: list[IndTrack]) -> tuple[Path, Path, Path]:
    """Write XX_tracks.csv, XX_tracksMeta.csv and XX_recordingMeta.csv; returns their paths."""
    data_dir.mkdir(parents=True, exist_ok=True)
    fps = meta.frame_rate
    parts, metas = [], []
    for tr in tracks:
        x, y = np.asarray(tr.x, dtype=np.float64), np.asarray(tr.y, dtype=np.float64)
        heading = np.asarray(tr.heading_rad, dtype=np.float64)
        n = len(x)
        frames = tr.initial_frame + np.arange(n)
        vx = _derivative(x, fps) if tr.vx is None else np.asarray(tr.vx, dtype=np.float64)
        vy = _derivative(y, fps) if tr.vy is None else np.asarray(tr.vy, dtype=np.float64)
        ax, ay = _derivative(vx, fps), _derivative(vy, fps)
        c, s = np.cos(heading), np.sin(heading)
        parts.append(pl.DataFrame({
            "recordingId": np.full(n, meta.recording_id), "trackId": np.full(n, tr.track_id),
            "frame": frames, "trackLifetime": np.arange(n),
            "xCenter": x, "yCenter": y, "heading": np.degrees(heading) % 360.0,
            "width": np.full(n, float(tr.width)), "length": np.full(n, float(tr.length)),
            "xVelocity": vx, "yVelocity": vy, "xAcceleration": ax, "yAcceleration": ay,
            "lonVelocity": c * vx + s * vy, "latVelocity": -s * vx + c * vy,
            "lonAcceleration": c * ax + s * ay, "latAcceleration": -s * ax + c * ay,
        }))
        metas.append({
            "recordingId": meta.recording_id, "trackId": tr.track_id, "initialFrame": int(frames[0]),
            "finalFrame": int(frames[-1]), "numFrames": n, "width": tr.width, "length": tr.length,
            "class": tr.agent_class,
        })
    prefix = f"{meta.recording_id:02d}"
    paths = (data_dir / f"{prefix}_tracks.csv", data_dir / f"{prefix}_tracksMeta.csv",
             data_dir / f"{prefix}_recordingMeta.csv")
    tracks_df = pl.concat(parts) if parts else pl.DataFrame(schema=dict.fromkeys(TRACK_COLUMNS, pl.Float64))
    with written_atomically(paths[0]) as tmp:
        tracks_df.select(TRACK_COLUMNS).write_csv(tmp, float_precision=5)
    with written_atomically(paths[1]) as tmp:
        pl.DataFrame(metas).write_csv(tmp)
    last_frame = max((m["finalFrame"] for m in metas), default=0)
    vrus = sum(m["class"] in ("pedestrian", "bicycle") for m in metas)
    recording_meta = pl.DataFrame([{
        "recordingId": meta.recording_id, "locationId": meta.location_id, "frameRate": fps,
        "speedLimit": meta.speed_limit, "weekday": meta.weekday, "startTime": meta.start_time,
        "duration": (last_frame + 1) / fps, "numTracks": len(metas), "numVehicles": len(metas) - vrus,
        "numVRUs": vrus, "latLocation": meta.lat_location, "lonLocation": meta.lon_location,
        "xUtmOrigin": meta.x_utm_origin, "yUtmOrigin": meta.y_utm_origin,
        "orthoPxToMeter": meta.ortho_px_to_meter,
    }])
    with written_atomically(paths[2]) as tmp:
        recording_meta.write_csv(tmp)
    return paths
