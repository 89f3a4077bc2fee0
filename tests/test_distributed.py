"""`starnet fit` under torchrun: 2 CPU processes (gloo), disjoint shards, one writer, resume."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

from model.data import StoreDataset
from model.training.distributed import World, epoch_batches

REPO = Path(__file__).resolve().parents[1]
SCRIPT = """
import sys
from pathlib import Path
from model.config import TrainConfig
from model.training.loop import fit

from tests.fakes import CHEAP
fit(Path(sys.argv[1]), Path(sys.argv[2]), "starnet", CHEAP,
    TrainConfig(epochs=int(sys.argv[3]), batch_size=16, lr=1e-3, max_val_samples=64), resume=True)
"""


def test_ranks_get_disjoint_shards_of_each_epoch(sim_data: Path) -> None:
    ds = StoreDataset(sim_data / "store" / "train")
    for epoch in (0, 1):
        shards = [[i for b in epoch_batches(ds, 16, 0, epoch, World(r, 2)) for i in b] for r in (0, 1)]
        assert len(shards[0]) == len(shards[1]) == len(ds) // 2 // 16 * 16
        assert not set(shards[0]) & set(shards[1])
    e0 = [i for b in epoch_batches(ds, 16, 0, 0, World(0, 2)) for i in b]
    e1 = [i for b in epoch_batches(ds, 16, 0, 1, World(0, 2)) for i in b]
    assert e0 != e1  # set_epoch reshuffles


def _torchrun(script: Path, data: Path, run: Path, epochs: int) -> subprocess.CompletedProcess:
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           str(script), str(data), str(run), str(epochs)], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=900)


def test_fit_under_torchrun_writes_one_run_and_resumes(sim_data: Path, tmp_path: Path) -> None:
    script = tmp_path / "fit_small.py"
    script.write_text(SCRIPT)
    run = tmp_path / "run"
    proc = _torchrun(script, sim_data, run, 1)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((run / "config.json").read_text())["world_size"] == 2
    assert sorted(p.name for p in run.iterdir() if p.suffix == ".pt") == ["best.pt", "last.pt"]
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    n = len(StoreDataset(sim_data / "store" / "train"))
    assert len(rows) == 1 and int(rows[0]["steps"]) == n // 2 // 16  # each rank: half of the epoch
    proc = _torchrun(script, sim_data, run, 2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resuming" in proc.stdout + proc.stderr
    assert [r["epoch"] for r in csv.DictReader((run / "metrics.csv").open())] == ["1", "2"]
