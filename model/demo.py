"""``starnet demo``: the whole tool on its own simulated data, on a fresh machine, in minutes.

simulate (inD format) -> prepare -> sample -> fit StarNet briefly -> evaluate against cv -> picture.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from model.config import RECIPES
from model.evaluate import evaluate_cv, evaluate_run, format_table
from model.plot import plot_prediction
from model.train import fit
from pipeline.prepare import prepare
from pipeline.progress import console
from pipeline.sampler import sample
from pipeline.simulate.run import simulate


def demo(out: Path, minutes: float = 4.0, train_minutes: float = 4.0, seed: int = 0, workers: int | None = None
         ) -> str:
    out = Path(out)
    console.rule("1/5 simulate: 3 recordings on the generated intersection (inD format)")
    simulate(out / "raw", "intersection", minutes=minutes, recordings=3, seed=seed)
    console.rule("2/5 prepare inD")
    prepare("inD", out / "raw", out / "staged", workers=workers)
    console.rule("3/5 sample (single-agent and joint)")
    sample(out / "staged", joint=True, workers=workers)
    console.rule(f"4/5 fit StarNet ({train_minutes:g} CPU-minutes, one thread)")
    # `starnet fit`'s default recipe on a CPU budget: the same result however busy the machine is.
    recipe = RECIPES["cpu"]
    cfg = replace(recipe.train, epochs=50, cpu_budget_min=train_minutes, seed=seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(recipe.threads)
    try:
        fit(out / "staged", out / "run", "starnet", model_cfg=recipe.model, train_cfg=cfg)
    finally:
        torch.set_num_threads(threads)
    console.rule("5/5 evaluate against constant velocity, and a picture")
    results = {"starnet": evaluate_run(out / "run", out / "staged", "val"), "cv": evaluate_cv(out / "staged", "val")}
    table = format_table("val", results)
    ids = pq.read_table(out / "staged" / "store" / "val" / "index.parquet", columns=["sample_id"])["sample_id"]
    pick = ids[int(np.random.default_rng(seed).integers(len(ids)))].as_py()
    plot_prediction(out / "run", out / "staged", pick, out / "prediction.png")
    return table + f"\npicture of {pick}: {out / 'prediction.png'}"
