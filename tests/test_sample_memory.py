"""Sampling in grids of a few windows: the same samples as one grid of the whole recording, in
memory that follows the agents a window can hold, not every track times the recording's length."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.config import SampleConfig
from pipeline.sampling.sampler import recording_jobs, recording_samples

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
    from pipeline.staging.prepare import prepare

    raw = write_release(tmp_path / "raw", 30_000, 4.0)
    staged = tmp_path / "staged"
    prepare("interaction", raw, staged, workers=1)
    run = measure([sys.executable, str(REPO / "cli.py"), "sample", "--data", str(staged), "--joint", "--workers",
                   "1"], interval=0.01)
    assert run.returncode == 0
    assert run.peak_rss_bytes < 600 * 2**20, f"peak {run.peak_rss_bytes / 2**20:.0f} MB"
    from pipeline.views.query import run_query

    # The long car is a target of every window, the one-frame cars neighbours where they stand.
    counts = run_query(staged, "SELECT count(*) AS n, max(num_neighbours) AS most FROM samples")
    assert counts["n"][0] == len(range(0, 2400 - SampleConfig().window + 1, SampleConfig().stride))
    assert counts["most"][0] >= 1


def test_tensor_stores_are_built_in_memory_that_does_not_grow_with_the_store(sim_data: Path, tmp_path: Path) -> None:
    """The train store of 60 copies of the simulated recordings (about 320 MB) is built with the
    peak memory of the store of one copy, give or take 150 MB: its arrays are written front to
    back (through memory maps, whose written pages stay resident, it took 350 MB more)."""
    import shutil

    from benchmarks._measure import measure

    def copies(n: int) -> Path:
        data = tmp_path / f"x{n}"
        for table in ("samples", "joint_samples"):
            for shard in sorted((sim_data / table).rglob("split=train/*.parquet")):
                for k in range(n):
                    target = data / shard.relative_to(sim_data).with_name(f"{shard.stem}c{k}.parquet")
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy(shard, target)
        return data

    script = "import sys; from pathlib import Path; from pipeline.config import SampleConfig; " \
             "from pipeline.sampling.tensor_store import build_store; " \
             "build_store(Path(sys.argv[1]), 'train', SampleConfig())"
    peaks = {}
    for n in (1, 60):
        data = copies(n)
        run = measure([sys.executable, "-c", script, str(data)], interval=0.01)
        assert run.returncode == 0
        peaks[n] = run.peak_rss_bytes
    size = sum(p.stat().st_size for p in (tmp_path / "x60" / "store" / "train").glob("*.npy"))
    assert size > 250 * 2**20
    assert peaks[60] - peaks[1] < 150 * 2**20, f"{peaks[1] / 2**20:.0f} MB -> {peaks[60] / 2**20:.0f} MB"
