"""Shared fixtures: paths to the real data in ../shared/data (skipped with a reason when absent)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from pipeline.staging.datasets.ind import LOCATIONS as IND_LOCATIONS

# One BLAS/OpenMP thread per test process (and the CLI subprocesses it starts): the suite runs two
# processes on two cores (pytest-xdist), where two threads each would only contend.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

#: Fixtures built once per process from the full shared data: the tests that use them run on one
#: xdist worker (``--dist loadgroup``), so the data is staged and sampled once, not once a worker.
SHARED_FIXTURES = {"interaction_raw", "staged_interaction", "sampled_interaction"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if SHARED_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group("shared_interaction"))

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
INTERACTION = SHARED_DATA / "INTERACTION-Dataset-DR-v1_1"
IND_MAPS = SHARED_DATA / "inD-maps" / "lanelets"
TEST_SCENARIO = SHARED_DATA / "interaction-test-scenario"

#: inD per-location (xUtmOrigin, yUtmOrigin, orthoPxToMeter) of the real recordingMeta files: the
#: project's one table of them (pipeline.staging.datasets.ind.LOCATIONS).
IND_ORIGINS = {k: (loc.x_utm_origin, loc.y_utm_origin, loc.ortho_px_to_meter) for k, loc in IND_LOCATIONS.items()}


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} is absent: this test needs the registration-only real data in ../shared/data")
    return path


@pytest.fixture(scope="session")
def interaction_raw() -> Path:
    return need(INTERACTION)


@pytest.fixture(scope="session")
def ind_maps() -> Path:
    return need(IND_MAPS)


@pytest.fixture(scope="session")
def staged_interaction(interaction_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """All shared INTERACTION recordings staged once per test session."""
    from pipeline.staging.prepare import prepare

    out = tmp_path_factory.mktemp("staged")
    prepare("interaction", interaction_raw, out, workers=2)
    return out


@pytest.fixture(scope="session")
def sampled_interaction(staged_interaction: Path) -> Path:
    """The staged shared INTERACTION data sampled (single-agent and joint) once per session."""
    from pipeline.sampling.sampler import sample

    sample(staged_interaction, joint=True, workers=2)
    return staged_interaction


@pytest.fixture(scope="session")
def sim_data(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """A small simulated inD-format intersection (2 x 1.5 min), staged and sampled with --joint.

    Built once per test run: the xdist workers share it (the first builds it under a file lock,
    in the run's temporary root), since no test writes into it (those that do work on a copy)."""
    if worker_id == "master":  # not under xdist: this run's own temporary folder
        return _build_sim_data(tmp_path_factory.mktemp("sim"))
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp().parent / "sim"  # the run's folder, above each worker's
    with FileLock(str(root) + ".lock"):
        if not (root / "built").is_file():
            shutil.rmtree(root, ignore_errors=True)
            _build_sim_data(root)
            (root / "built").touch()
    return root / "staged"


def _build_sim_data(root: Path) -> Path:
    from pipeline.sampling.sampler import sample
    from pipeline.simulate.simulator import simulate
    from pipeline.staging.prepare import prepare

    simulate(root / "raw", "intersection", minutes=1.5, recordings=2, seed=3)
    prepare("inD", root / "raw", root / "staged", workers=1)
    sample(root / "staged", joint=True, workers=1)
    return root / "staged"
