"""What a run folder keeps between epochs and processes: config.json, best.pt (the best val
minFDE's weights) and last.pt (everything a resume needs). Checkpoints hold only tensors and plain
values, are written atomically under the run's weights lock and loaded with weights_only=True."""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from pathlib import Path

import torch

from model.finite import check_weights
from model.run import RunConfig, load_checkpoint, load_weights, save_checkpoint, warm_start
from model.training.budget import Budget
from model.training.state import TrainingRun
from pipeline.errors import InputError
from pipeline.infra.lock import weights_lock
from pipeline.infra.progress import console, labelled


@dataclass
class Best:
    """The best validation so far: its minFDE and epoch (1-based; -1: none yet)."""

    min_fde: float = float("inf")
    epoch: int = -1


@dataclass
class Resumed:
    """Where a run starts: its first epoch (0: fresh), its best so far and its clock."""

    epoch: int
    best: Best
    clock: Budget


def start_or_resume(run: TrainingRun, out: Path, resume: bool) -> Resumed:
    """``run`` set from RUN/last.pt, or a fresh start."""
    last = out / "last.pt"
    if resume and last.is_file():
        remedy = "start the run again with --overwrite (best.pt, if readable, still holds its best weights)"
        state = load_checkpoint(last, run.device, remedy)
        check_weights(state["model"], last, remedy)
        # Another model's names or shapes (another store history, other sizes): one line.
        load_weights(run.model, state["model"], last, "this run's model",
                     "resume with the options and data it was started with")
        try:
            run.opt.load_state_dict(state["optimizer"])
        except ValueError as err:  # e.g. resumed with another context_restart than it was trained with
            raise InputError(last, f"its optimiser state does not fit this run's settings ({err}); resume with "
                             "the options it was started with") from None
        run.schedule.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"])
        run.warmup.start = state.get("context_start")
        if run.world.main:
            console.print(f"resuming {out} after epoch {state['epoch'] + 1}")
        return Resumed(state["epoch"] + 1, Best(state["best"], state["best_epoch"]),
                       Budget(state["spent_s"], state["cpu_s"]))
    if run.world.main and resume:
        console.print(labelled("warning:", "yellow", f"nothing to resume in {out}; starting fresh"))
    # A folder's old run (--overwrite) stays whole until this run's first epoch replaces its files.
    return Resumed(0, Best(), Budget())


def initialise(run: TrainingRun, out: Path, init: Path | None, fresh: bool) -> dict | None:
    """A fresh run with ``init`` takes that run's matching weights; a resumed one keeps the record
    of what it was initialised from (its weights come from last.pt). config.json's "init"."""
    if not fresh:
        return RunConfig.load(out).init if (out / "config.json").is_file() else None
    if init is None:
        return None
    warm = warm_start(run.model, init)
    if run.world.main:
        modules = sorted({name.rsplit(".", 1)[0] for name in warm.new})
        new = f" ({', '.join(modules)})" if modules else ""
        console.print(f"initialised from {init} (best.pt {warm.checkpoint_sha256}): "
                      f"{len(warm.loaded)} tensors loaded, {len(warm.new)} new{new}")
    return warm.record()


def run_record(run: TrainingRun, out: Path, data: Path, model_name: str, init_record: dict | None,
               fresh: bool) -> RunConfig:
    """config.json: what was trained, on what, how; written with each epoch's checkpoints (so a
    folder's old run, replaced with --overwrite, stays whole until the new one has weights). A
    fresh run draws the id its checkpoints carry; a resumed one keeps its own."""
    kept = not fresh and (out / "config.json").is_file()
    run_id = RunConfig.load(out).run_id if kept else uuid.uuid4().hex[:16]
    return RunConfig(model_name, run.model_cfg, run.cfg, str(Path(data).resolve()), run.device, run.world.size,
                     torch.get_num_threads(), init_record, run_id)


def save_epoch(run: TrainingRun, out: Path, epoch: int, improved: bool, best: Best, clock: Budget) -> None:
    """config.json, best.pt when ``improved``, and last.pt, together under the weights lock."""
    run_id = run.record.run_id
    with weights_lock(out, shared=False):
        run.record.save(out)
        if improved:
            save_checkpoint({"model": run.model.state_dict(), "epoch": epoch, "run_id": run_id}, out / "best.pt")
        save_checkpoint({"model": run.model.state_dict(), "optimizer": run.opt.state_dict(),
                         "scheduler": run.schedule.state_dict(), "epoch": epoch, "best": best.min_fde,
                         "best_epoch": best.epoch, "rng": torch.get_rng_state(), "spent_s": clock.wall_s(),
                         "cpu_s": clock.cpu_s(), "context_start": run.warmup.start, "run_id": run_id},
                        out / "last.pt")
