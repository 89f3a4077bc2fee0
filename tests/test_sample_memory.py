"""Sampling in grids of a few windows: the same samples as one grid of the whole recording, in
memory that follows the agents a window can hold, not every track times the recording's length."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.config import SampleConfig
from pipeline.sampler import recording_jobs, recording_samples

REPO = Path(__file__).resolve().parents[1]


def _same_samples(data: Path, jobs: int) -> None:
    cfg = SampleConfig()
    checked = 0
    for job in recording_jobs(data, joint=True)[:jobs]:
        whole = recording_samples(job, cfg, max_cells=10**12)
        for max_cells in (1, 50_000):  # one window per grid; a few windows per grid
            parts = recording_samples(job, cfg, max_cells=max_cells)
            for a, b in zip(whole, parts, strict=True):
                assert (a is None) == (b is None)
                if a is not None:
                    assert a.equals(b), (job.info, max_cells)
                    checked += a.num_rows
    assert checked > 0


def test_grids_of_windows_give_the_samples_of_the_whole_grid(sim_data: Path) -> None:
    _same_samples(sim_data, jobs=2)


def test_grids_of_windows_give_the_samples_of_the_whole_grid_on_real_data(staged_interaction: Path) -> None:
    _same_samples(staged_interaction, jobs=3)


def test_many_one_frame_tracks_sample_in_bounded_memory(tmp_path: Path) -> None:
    """30,000 one-frame tracks over a 4-minute recording: a dense grid of every track would hold
    30,000 x 2,400 cells (about 3 GB)."""
    from benchmarks._measure import measure
    from benchmarks.short_tracks import write_release
    from pipeline.prepare import prepare

    raw = write_release(tmp_path / "raw", 30_000, 4.0)
    staged = tmp_path / "staged"
    prepare("interaction", raw, staged, workers=1)
    run = measure([sys.executable, str(REPO / "cli.py"), "sample", "--data", str(staged), "--joint", "--workers",
                   "1"], interval=0.01)
    assert run.returncode == 0
    assert run.peak_rss_bytes < 600 * 2**20, f"peak {run.peak_rss_bytes / 2**20:.0f} MB"
    from pipeline.query import run_query

    # The long car is a target of every window, the one-frame cars neighbours where they stand.
    counts = run_query(staged, "SELECT count(*) AS n, max(num_neighbours) AS most FROM samples")
    assert counts["n"][0] == len(range(0, 2400 - SampleConfig().window + 1, SampleConfig().stride))
    assert counts["most"][0] >= 1
