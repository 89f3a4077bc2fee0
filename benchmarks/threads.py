"""Training throughput on 1 and 2 torch threads, on an idle machine and with one core busy.

Why: `starnet fit`'s default thread count must not collapse when the machine is shared (a second
run, an evaluation, a browser). Each setting trains the default recipe's StarNet for a fixed
number of steps on shuffled batches of a real tensor store, in a fresh process (a torch
process's thread count is set once), and reports samples per wall-second and per CPU-second.
"Busy" runs one spinning process beside it, pinned to no core, as another user's job would be.

    python benchmarks/threads.py --data STAGED          # the shared INTERACTION store
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys, time
import numpy as np, torch
sys.path.insert(0, {repo!r})
from model.config import RECIPES
from model.data import StoreDataset
from model.training.losses import wta_loss
from model.registry import build_model
from model.training.schedule import make_optimizer
torch.set_num_threads({threads})
recipe = RECIPES["cpu"]
ds = StoreDataset({store!r})
rng = np.random.default_rng(0)
model = build_model("starnet", recipe.model)
opt = make_optimizer(list(model.parameters()), recipe.train.lr)
model.train()
def step():
    batch = ds.__getitems__(sorted(rng.integers(0, len(ds), recipe.train.batch_size).tolist()))
    pred, logits, _ = model(batch)
    loss, _ = wta_loss(pred, logits, batch.future)
    opt.zero_grad(); loss.backward(); opt.step()
for _ in range(3):
    step()
wall, cpu = time.perf_counter(), time.process_time()
for _ in range({steps}):
    step()
n = {steps} * recipe.train.batch_size
print(json.dumps({{"wall": n / (time.perf_counter() - wall), "cpu": n / (time.process_time() - cpu)}}))
"""


def measure(store: Path, threads: int, steps: int, busy: bool) -> dict[str, float]:
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        code = WORKER.format(repo=str(REPO), store=str(store), threads=threads, steps=steps)
        env = os.environ | {"OMP_NUM_THREADS": str(threads)}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
        return json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="staged data with a train tensor store")
    ap.add_argument("--steps", type=int, default=30, help="timed training steps per setting")
    args = ap.parse_args()
    store = args.data / "store" / "train"
    print(f"{os.cpu_count()} cores; default recipe StarNet, batch of the recipe, {args.steps} steps per setting")
    print("| torch threads | machine | samples / wall-s | samples / CPU-s |")
    print("|---|---|---|---|")
    for busy in (False, True):
        for threads in (1, 2):
            t = time.perf_counter()
            r = measure(store, threads, args.steps, busy)
            print(f"| {threads} | {'one core busy' if busy else 'idle'} | {r['wall']:.0f} | {r['cpu']:.0f} |"
                  f"  ({time.perf_counter() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
