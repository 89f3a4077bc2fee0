"""The incremental runner every writing stage shares: which jobs are current, adopted or to run,
and that a run records what it ran and skips or raises on bad input."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from pipeline.errors import InputError
from pipeline.infra.incremental import Freshness, plan, run_recorded
from pipeline.infra.store import Inputs, Manifest, stamp_files


@dataclass(frozen=True)
class _Job:
    name: str
    source: Path


def _fresh(root: Path, chash: str = "h1") -> Freshness[_Job]:
    return Freshness(chash, outputs=lambda j: (f"out/{j.name}.txt",), inputs=lambda j: Inputs(root, (j.source,)))


def _write(root: Path, manifest: Manifest, job: _Job, fresh: Freshness[_Job]) -> None:
    (root / "out").mkdir(exist_ok=True)
    (root / fresh.outputs(job)[0]).write_text(job.source.read_text().upper())
    manifest.record(fresh.outputs(job)[0], fresh.config_hash, stamp_files(fresh.inputs(job)))


def test_plan_sorts_jobs_into_current_adopted_and_stale(tmp_path: Path) -> None:
    jobs = [_Job(name, tmp_path / f"{name}.in") for name in ("a", "b", "c", "d")]
    for job in jobs:
        job.source.write_text(job.name)
    fresh, folder, staging = _fresh(tmp_path), Manifest(tmp_path, "folder.json"), Manifest(tmp_path, "staged.json")
    _write(tmp_path, folder, jobs[0], fresh)  # current
    _write(tmp_path, staging, jobs[1], fresh)  # finished by a killed run
    _write(tmp_path, folder, jobs[2], fresh)
    jobs[2].source.write_text("edited")  # its input changed since
    planned = plan(jobs, fresh, folder, staging)
    assert [j.name for j in planned.current] == ["a"]
    assert [j.name for j in planned.adopted] == ["b"]
    assert [j.name for j in planned.todo] == ["c", "d"]
    # Other settings make everything stale; without a staging area nothing is adopted.
    assert [j.name for j in plan(jobs, _fresh(tmp_path, "h2"), folder, staging).todo] == ["a", "b", "c", "d"]
    assert [j.name for j in plan(jobs, fresh, folder).todo] == ["b", "c", "d"]


def test_a_run_records_each_result_and_bad_input_raises_or_is_skipped(tmp_path: Path) -> None:
    jobs = [_Job(name, tmp_path / f"{name}.in") for name in ("good", "bad", "fine")]
    for job in jobs:
        job.source.write_text(job.name)

    def work(job: _Job) -> str:
        if job.name == "bad":
            raise InputError(job.source, "not what a job reads")
        return job.source.read_text()

    recorded: list[str] = []
    with pytest.raises(InputError, match=r"bad\.in: not what a job reads"):
        run_recorded(jobs, work, lambda job, result: recorded.append(result) or 1, label="test", unit="jobs",
                     workers=1, size=lambda j: 0)
    skipped: list[str] = []
    recorded.clear()
    run_recorded(jobs, work, lambda job, result: recorded.append(result) or 1, label="test", unit="jobs",
                 workers=1, size=lambda j: 0, skip=lambda exc: skipped.append(str(exc)))
    assert sorted(recorded) == ["fine", "good"] and skipped == [f"{tmp_path / 'bad.in'}: not what a job reads"]
