"""``starnet fit``: train a model on a split's tensor store, validate every epoch, checkpoint.

A run is a few named steps (:func:`_fit`): build the model and its data, start or resume, then
per epoch train its steps and end it (fresh BatchNorm statistics, validation, the schedule,
checkpoints, the log). Each lever's code lives with it: the context warm-up in warmup.py, the
learning-rate schedule in schedule.py, the losses in losses.py, the run folder in checkpoints.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset

from model.config import BUDGET_EPOCHS, ModelConfig, TrainConfig
from model.data import identity_collate
from model.finite import NonFiniteTraining, check_step, check_weights, stopped
from model.inference.predict import open_split, validate
from model.registry import JOINT, build_model
from model.run import check_run_folder
from model.training.budget import Budget
from model.training.checkpoints import Best, initialise, run_record, save_epoch, start_or_resume
from model.training.curve import draw_training_curve
from model.training.distributed import World, any_rank, barrier, epoch_batches, join, leave
from model.training.log import best_row, log_epoch, tensorboard
from model.training.losses import batch_loss, check_loss
from model.training.schedule import Schedule, make_optimizer
from model.training.state import TrainingRun
from model.training.warmup import ContextWarmup
from pipeline.errors import InputError
from pipeline.infra.lock import folder_lock
from pipeline.infra.ownership import check_output
from pipeline.infra.progress import console, labelled, progress_bar
from pipeline.infra.store import remove_stale_temporaries
from pipeline.sampling.tensor_store import store_dir


@dataclass
class FitReport:
    epochs_run: int
    best_epoch: int
    best_val: dict[str, float]
    samples_per_s: float
    stopped_by_budget: bool
    stop_reason: str = ""  # why training stopped, as a user reads it

    def summary(self, out: Path) -> str:
        """fit's last lines: why it stopped, the best epoch's figures, where the run is and what next."""
        val = {k[4:]: v for k, v in self.best_val.items() if k.startswith("val_")}
        samples = int(val.pop("samples", 0))
        figures = ", ".join(f"{k} {v:.4g}" for k, v in val.items())
        best = (f"best epoch {self.best_epoch} (val, {samples} samples): {figures}" if figures
                else "no val split: best.pt is the last epoch")
        return (f"{self.stop_reason}; {self.epochs_run} epochs at {self.samples_per_s:.0f} samples/s\n"
                f"{best}\nrun: {out}\nnext: starnet evaluate {out}\n      starnet predict {out}")


def refresh_batchnorm(model: torch.nn.Module, ds: Dataset, batch_size: int, batches: int = 100, seed: int = 0
                      ) -> None:
    """Re-estimate every BatchNorm's running statistics on ``batches`` random training batches with
    the current weights (precise BN), leaving the weights untouched; on a dataset smaller than
    that, on as many batches as make one pass over it.

    Why: the running averages collected during an epoch describe weights that kept moving; with
    the decoder's BN after unnormalised embeddings they lag far enough behind that eval-mode
    predictions were measured 60 % worse than the same weights with fresh statistics (minADE
    0.47 vs 0.29 m). An exact average over fixed weights costs about 3 % of an epoch.
    """
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the refresh batches
    device = next(model.parameters()).device
    rng = np.random.default_rng(seed)
    model.train()
    with torch.no_grad():
        for _ in range(min(batches, -(-len(ds) // batch_size))):
            idx = rng.integers(0, len(ds), batch_size).tolist()
            model(ds.__getitems__(idx).to(device))
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
    model.eval()


def val_indices(n: int, cap: int, seed: int) -> np.ndarray:
    """The validation subset of a split of ``n`` samples: ``cap`` of them drawn with ``seed``, sorted (0: all)."""
    if cap <= 0 or cap >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, cap, replace=False))


def fit(data: Path, out: Path, model_name: str = "starnet", model_cfg: ModelConfig | None = None,
        train_cfg: TrainConfig | None = None, device: str = "cpu", resume: bool = False,
        init: Path | None = None, overwrite: bool = False) -> FitReport:
    """Train ``model_name`` on DATA's train store into OUT; ``init``: start from another run's
    best weights (every tensor whose name and shape match, :func:`model.run.warm_start`).
    A folder that already holds a run is refused unless ``resume`` (continue it, on the same
    data and model) or ``overwrite`` (replace it: its files stay until the new run writes its own).

    >>> cpu = starnet.RECIPES["cpu"]  # what `starnet fit` trains by default
    >>> report = starnet.fit(data, tmp / "run", "starnet", cpu.model, replace(cpu.train, epochs=1))
    >>> report.epochs_run, (tmp / "run" / "best.pt").is_file()
    (1, True)
    """
    model_cfg = model_cfg or ModelConfig()
    train_cfg = train_cfg or TrainConfig()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "is a file, not a folder (--out names the run folder)")
    check_output(out, "--out", "run", inputs=(Path(data),))
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda", "no CUDA device is available")
    world = join(device)
    device = world.device
    try:
        # Rank 0 writes the run folder, so it alone holds the folder's lock.
        with folder_lock(out, "fit") if world.main else contextlib.nullcontext():
            check_run_folder(out, data, model_name, resume, overwrite)
            if world.main:
                remove_stale_temporaries(out)  # a killed run's half-written checkpoints
            return _fit(data, out, model_name, model_cfg, train_cfg, device, resume, world, init)
    finally:
        leave(world)


def _check(train_ds: Dataset, data: Path, model_name: str, train_cfg: TrainConfig) -> None:
    if len(train_ds) < train_cfg.batch_size:
        raise InputError(store_dir(data, "train"), f"only {len(train_ds)} samples, fewer than one batch")
    ContextWarmup.check(train_cfg, model_name)
    check_loss(train_cfg, model_name)


def _train_epoch(run: TrainingRun, epoch: int, clock: Budget) -> tuple[int, dict[str, float], bool]:
    """One epoch (or until the budget ends): (steps, summed losses, stopped by the budget)."""
    cfg = run.cfg
    sampler = epoch_batches(run.train_ds, cfg.batch_size, cfg.seed, epoch, run.world)
    loader = DataLoader(run.train_ds, batch_sampler=sampler, collate_fn=identity_collate)
    run.model.train()
    sums = {"loss": 0.0, "reg": 0.0, "cls": 0.0}
    steps = 0
    t_epoch = time.perf_counter()
    with progress_bar(disable=not run.world.main) as bar:
        of = "" if cfg.epochs >= BUDGET_EPOCHS else f"/{cfg.epochs}"
        task = bar.add_task(f"epoch {epoch + 1}{of}", total=len(sampler), rate="")
        for batch in loader:
            progress = max(run.done_steps / run.total_steps, clock.used())
            batch = run.warmup.step_batch(batch.to(run.device), progress, run.done_steps / run.steps_per_epoch)
            run.schedule.before_step(progress)
            loss, info = batch_loss(run.cfg, run.net, batch)
            run.opt.zero_grad()
            loss.backward()
            check_step(run.model, info["loss"], epoch, steps + 1)
            run.opt.step()
            steps += 1
            run.done_steps += 1
            run.seen += len(batch)
            for k in sums:
                sums[k] += info[k]
            rate = steps * cfg.batch_size / (time.perf_counter() - t_epoch)
            bar.update(task, advance=1, rate=f"loss {info['loss']:.3f}, {rate:.0f} {run.unit}/s")
            if any_rank(clock.used() > 1.0, run.world):
                return steps, sums, True
    return steps, sums, False


def _build(data: Path, model_name: str, model_cfg: ModelConfig, train_cfg: TrainConfig, device: str,
           world: World) -> tuple[TrainingRun, Dataset | None]:
    """The model, its optimiser, schedule and warm-up, and the train and val datasets (val: None without one)."""
    train_ds = open_split(model_name, store_dir(data, "train"))
    val_path = store_dir(data, "val")
    val_ds = open_split(model_name, val_path) if (val_path / "meta.json").is_file() else None
    _check(train_ds, data, model_name, train_cfg)
    # The store decides how many past steps a model reads (the map-less mlp's input size).
    model_cfg = dataclasses.replace(model_cfg, history=int(train_ds.meta["config"]["history"]))
    torch.manual_seed(train_cfg.seed)  # the same initial weights on every rank
    model = build_model(model_name, model_cfg).to(device)
    # --no-map leaves the star graph unused, which DDP must be told about.
    net = DistributedDataParallel(model, find_unused_parameters=not model_cfg.use_map) if world.distributed \
        else model
    warmup = ContextWarmup(train_cfg)
    opt = make_optimizer(warmup.parameter_groups(model), train_cfg.lr, train_cfg.weight_decay)
    steps_per_epoch = len(train_ds) // world.size // train_cfg.batch_size
    run = TrainingRun(model, net, opt, Schedule(opt, train_cfg, warmup), warmup, train_ds, train_cfg, device, world,
                      "scenes" if model_name in JOINT else "samples", steps_per_epoch * train_cfg.epochs,
                      model_cfg=model_cfg, steps_per_epoch=steps_per_epoch)
    return run, val_ds


def _end_epoch(run: TrainingRun, out: Path, epoch: int, row: dict, val_ds: Dataset | None,
               val_idx: np.ndarray | None, best: Best, clock: Budget, board) -> None:
    """Fresh BatchNorm statistics, validation, the plateau rule, best.pt and last.pt, the log row."""
    kept = stopped(epoch)
    check_weights(run.model.state_dict(), f"epoch {epoch + 1}", kept)
    train_ds, val_ds = run.warmup.epoch_end_sets(run.model, run.model_cfg, run.train_ds, val_ds)
    refresh_batchnorm(run.model, train_ds, max(run.cfg.batch_size, 32), seed=run.cfg.seed * 1000 + epoch)
    # Every rank validates the same subset with the same weights, so plateau decisions agree.
    improved = val_ds is None
    if val_ds is not None:
        try:
            val = validate(run.model, val_ds, val_idx, run.device)
        except InputError:  # the model's answers are not finite
            raise NonFiniteTraining(f"epoch {epoch + 1}", f"validation is not finite: {kept}") from None
        row |= {f"val_{k}": v for k, v in val.items()}
        run.schedule.after_validation(val["minFDE"])
        improved = val["minFDE"] < best.min_fde
        best.min_fde = min(best.min_fde, val["minFDE"])
    if improved:
        best.epoch = epoch + 1
    if run.world.main:
        save_epoch(run, out, epoch, improved, best, clock)
        log_epoch(out, row, board, fresh=epoch == run.first_epoch == 0)


def _fit(data: Path, out: Path, model_name: str, model_cfg: ModelConfig, train_cfg: TrainConfig, device: str,
         resume: bool, world: World, init: Path | None) -> FitReport:
    """Build, start or resume, then one epoch after another until the epochs or the budget end."""
    run, val_ds = _build(data, model_name, model_cfg, train_cfg, device, world)
    if val_ds is None and world.main:
        console.print(labelled("warning:", "yellow", f"{store_dir(data, 'val')}: no val split in this data (no "
                               "recording fell into it); training without validation, best.pt is the last epoch"))
    out.mkdir(parents=True, exist_ok=True)
    start = start_or_resume(run, out, resume)
    best, clock = start.best, start.clock
    clock.budget, clock.cpu_budget = train_cfg.time_budget_min * 60.0, train_cfg.cpu_budget_min * 60.0
    run.done_steps = start.epoch * run.steps_per_epoch
    run.first_epoch = start.epoch
    run.record = run_record(run, out, data, model_name, initialise(run, out, init, fresh=start.epoch == 0),
                            fresh=start.epoch == 0)
    val_idx = val_indices(len(val_ds), train_cfg.max_val_samples, train_cfg.seed) if val_ds else None
    board = tensorboard(out) if world.main else None
    # A run resumed after its budget was spent has nothing left to do (and must not train a step).
    spent_already = start.epoch > 0 and clock.used() >= 1.0
    train_time, by_budget, epoch = 0.0, spent_already, start.epoch - 1
    for epoch in range(start.epoch, start.epoch if spent_already else train_cfg.epochs):
        t_epoch = time.perf_counter()
        steps, sums, by_budget = _train_epoch(run, epoch, clock)
        train_time += time.perf_counter() - t_epoch
        row = {"epoch": epoch + 1, "steps": steps, "lr": run.opt.param_groups[0]["lr"],
               "wall_s": round(clock.wall_s(), 1), "cpu_s": round(clock.cpu_s(), 1),
               **{f"train_{k}": v / max(steps, 1) for k, v in sums.items()}}
        _end_epoch(run, out, epoch, row, val_ds, val_idx, best, clock, board)
        if by_budget:
            break
    reason = clock.reached() if by_budget else f"{train_cfg.epochs} of {train_cfg.epochs} epochs done"
    if world.main and (out / "metrics.csv").is_file():
        draw_training_curve(out / "metrics.csv", out / "curve.png")
    barrier(world)  # rank 0's files are complete before any rank returns
    return FitReport(epoch + 1, best.epoch, best_row(out / "metrics.csv", best.epoch),
                     run.seen / max(train_time, 1e-9), by_budget, reason)
