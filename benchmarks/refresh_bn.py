"""Give a run folder trained without precise BN fresh BatchNorm statistics.

`starnet fit` re-estimates BatchNorm statistics before every validation and checkpoint
(model.training.loop.refresh_batchnorm). Runs trained without it validated with stale running averages and
picked best.pt by those numbers; training itself (batch statistics) was unaffected. This applies
the same refresh to RUN/last.pt and writes it as RUN/best.pt (the old one is kept as
best-stale-bn.pt), so that `starnet evaluate RUN` measures the final weights properly.

    python benchmarks/refresh_bn.py RUN --data STAGED
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from model.inference.predict import open_split
from model.run import RunConfig, load_checkpoint, model_from_config, save_checkpoint
from model.training.loop import refresh_batchnorm
from pipeline.sampling.tensor_store import store_dir


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--data", type=Path, required=True)
    args = ap.parse_args()
    config = RunConfig.load(args.run)
    model = model_from_config(config)
    state = load_checkpoint(args.run / "last.pt")
    model.load_state_dict(state["model"])
    refresh_batchnorm(model, open_split(config.model, store_dir(args.data, "train")),
                      max(config.train_config.batch_size, 32))
    best = args.run / "best.pt"
    if best.is_file():
        best.replace(args.run / "best-stale-bn.pt")
    save_checkpoint({"model": model.state_dict(), "epoch": state["epoch"]}, best)
    print(f"{best}: weights of epoch {state['epoch'] + 1} with refreshed BatchNorm statistics")


if __name__ == "__main__":
    main()
