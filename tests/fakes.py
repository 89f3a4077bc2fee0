"""Small raw datasets written by the tests themselves, in the official layouts, and a small model."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from model.config import ModelConfig
from pipeline.staging.datasets.ind_format import IndRecordingMeta, IndTrack, write_ind_recording

#: A straight two-lane road along +x near lat = lon = 0 (INTERACTION's projection origin).
FAKE_MAP = """<?xml version='1.0'?>
<osm version='0.6' generator='test'>
  <node id='1' lat='0.0' lon='0.0' /><node id='2' lat='0.0' lon='0.002' />
  <node id='3' lat='0.0000316' lon='0.0' /><node id='4' lat='0.0000316' lon='0.002' />
  <node id='5' lat='0.0000632' lon='0.0' /><node id='6' lat='0.0000632' lon='0.002' />
  <way id='10'><nd ref='1'/><nd ref='2'/><tag k='type' v='curbstone'/></way>
  <way id='11'><nd ref='3'/><nd ref='4'/><tag k='type' v='line_thin'/><tag k='subtype' v='dashed'/></way>
  <way id='12'><nd ref='5'/><nd ref='6'/><tag k='type' v='curbstone'/></way>
  <relation id='20'><member type='way' ref='11' role='left'/><member type='way' ref='10' role='right'/>
    <tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>
  <relation id='21'><member type='way' ref='12' role='left'/><member type='way' ref='11' role='right'/>
    <tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>
</osm>
"""

HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def interaction_rows(n_tracks: int, n_frames: int, first_frame: int = 1) -> list[str]:
    """Cars driving along +x in the lower lane at 8-12 m/s, one after another."""
    rows = []
    for t in range(1, n_tracks + 1):
        v = 8.0 + t % 5
        for f in range(first_frame, first_frame + n_frames):
            x = 5.0 * t + v * 0.1 * (f - first_frame)
            rows.append(f"{t},{f},{100 * f},car,{x:.3f},1.750,{v:.3f},0.000,0.000,4.500,1.800")
    return rows


def write_interaction_release(root: Path, recordings: int = 3, scenario: str = "DR_TEST_Road",
                              val: tuple[int, ...] = (1,)) -> Path:
    """An INTERACTION-layout folder with one scenario of ``recordings`` vehicle files."""
    (root / "maps").mkdir(parents=True, exist_ok=True)
    (root / "maps" / f"{scenario}.osm").write_text(FAKE_MAP)
    tdir = root / "recorded_trackfiles" / scenario
    tdir.mkdir(parents=True, exist_ok=True)
    for r in range(recordings):
        rows = interaction_rows(n_tracks=4 + r, n_frames=80)
        (tdir / f"vehicle_tracks_{r:03d}.csv").write_text("\n".join([HEADER, *rows]) + "\n")
    stems = [f"vehicle_tracks_{v:03d}" for v in val]
    listing = [f"{scenario} ", *stems, "", "DR_ABSENT_Scenario", "vehicle_tracks_000"]
    val_list = root / "recorded_trackfiles" / "validation-set-list_INTERACTION-dataset_v1.txt"
    val_list.write_text("\n".join(listing) + "\n")
    return root


def circle_track(track_id: int, center: tuple[float, float], radius: float, speed: float, n: int,
                 initial_frame: int = 0, fps: float = 25.0, phase: float = 0.0, cls: str = "car") -> IndTrack:
    """A vehicle driving counter-clockwise on a circle: exact positions and headings at every frame."""
    t = np.arange(n) / fps
    ang = phase + speed * t / radius
    return IndTrack(
        track_id=track_id, agent_class=cls, initial_frame=initial_frame,
        x=center[0] + radius * np.cos(ang), y=center[1] + radius * np.sin(ang),
        heading_rad=ang + np.pi / 2, length=4.6, width=1.9,
    )


def write_ind_release(root: Path, maps_dir: Path, recordings: list[tuple[IndRecordingMeta, list[IndTrack]]]) -> Path:
    """An inD-layout folder: the given recordings plus the real map folders they use."""
    lanelets = root / "maps" / "lanelets"
    lanelets.mkdir(parents=True, exist_ok=True)
    for meta, tracks in recordings:
        src = next(maps_dir.glob(f"*/location{meta.location_id}.osm"))
        (lanelets / src.parent.name).mkdir(exist_ok=True)
        (lanelets / src.parent.name / src.name).write_bytes(src.read_bytes())
        write_ind_recording(root / "data", meta, tracks)
    return root


def killed_at_rename(n: int, call: str) -> str:
    """Python source that runs ``call`` and SIGKILLs itself just before the n-th atomic rename
    of a pipeline output (no cleanup runs: what an interrupted run leaves behind)."""
    return (
        "import os, signal, pipeline.infra.store as s\n"
        "real = os.replace\ncalls = []\n"
        "def replace(a, b):\n"
        "    calls.append(b)\n"
        f"    if len(calls) == {n}:\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "    real(a, b)\n"
        "s.os.replace = replace\n"
        f"{call}\n"
    )


def sleepy_job(folder: str) -> None:
    """A worker job for the orphan test: note this worker's pid, then outlive any test."""
    import os
    import time

    Path(folder, f"{os.getpid()}.pid").write_text("")
    time.sleep(120)


#: A model small enough for tests to train in seconds (the real sizes are tested for shape only).
SMALL = ModelConfig(d_track=32, d_action=16, heads=4, decoder_widths=(64, 32), gru_hidden=64, gru_layers=1)
#: SMALL as the cpu recipe trains it (MLP track encoders, nearest 8 chunks / 4 neighbours): a tenth
#: of the CPU, for the tests of the training loop itself (schedules, budgets, resume, seeds).
CHEAP = dataclasses.replace(SMALL, map_chunks=8, neighbours=4, track_encoder="mlp")


def fit_batch(model, batch: dict, steps: int, lr: float = 3e-3) -> float:
    """Train ``model`` on one fixed batch for ``steps`` Adam steps; its best-mode ADE (m) after, in eval mode."""
    import torch

    from model.training.losses import wta_loss

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    for _ in range(steps):
        pred, logits, _ = model(batch)
        loss, _info = wta_loss(pred, logits, batch.future)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = model(batch)[0]
    return float(torch.linalg.vector_norm(pred - batch.future[:, None], dim=-1).mean(-1).min(-1).values.mean())
