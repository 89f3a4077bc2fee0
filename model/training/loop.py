"""``starnet fit``: train a model on a split's tensor store, validate every epoch, checkpoint.

RUN/ holds config.json (model, training and data settings), metrics.csv (one row per epoch),
last.pt (everything needed to resume) and best.pt (weights with the best val minFDE).
Checkpoints hold only tensors and plain values and are loaded with weights_only=True.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset

from model.batch import Batch
from model.config import BUDGET_EPOCHS, ModelConfig, TrainConfig
from model.data import TargetOnlyDataset, identity_collate
from model.finite import NonFiniteTraining, check_step, check_weights, stopped
from model.inference.predict import open_split, validate
from model.registry import JOINT, build_model
from model.run import RunConfig, check_run_folder, load_checkpoint, load_weights, save_checkpoint, warm_start
from model.starnet import StarNet
from model.training.budget import Budget
from model.training.curve import draw_training_curve
from model.training.distributed import World, any_rank, barrier, epoch_batches, join, leave
from model.training.log import best_row, log_epoch, tensorboard
from model.training.losses import joint_wta_loss, wta_loss
from pipeline.errors import InputError
from pipeline.infra.lock import folder_lock, weights_lock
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


def make_optimizer(model: torch.nn.Module, lr: float, context_group: bool = False) -> torch.optim.Optimizer:
    """Adam with its fused kernel where this torch has one (one pass over all parameters instead
    of ~10 small operations per tensor: 5 % of a CPU training step, benchmarks/README.md).
    ``context_group``: the model's context modules' parameters in a second group (their own
    schedule, ``TrainConfig.context_restart``)."""
    params: list = list(model.parameters())
    if context_group and hasattr(model, "context_modules"):
        own = {id(p) for m in model.context_modules() for p in m.parameters()}
        params = [{"params": [p for p in params if id(p) not in own], "context": False},
                  {"params": [p for p in params if id(p) in own], "context": True}]
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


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


@dataclass
class _Run:
    """What one training process works with: model, optimiser, schedule, data, and where it stands."""

    model: torch.nn.Module
    net: torch.nn.Module  # the model, or its DistributedDataParallel wrapper
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.ReduceLROnPlateau
    train_ds: Dataset
    cfg: TrainConfig
    device: str
    world: World
    unit: str  # "samples" or "scenes"
    total_steps: int
    model_cfg: ModelConfig = dataclasses.field(default_factory=ModelConfig)  # as built (history from the store)
    steps_per_epoch: int = 0
    done_steps: int = 0
    seen: int = 0
    context_start: float | None = None  # the run's progress (0..1) at its first step with context
    first_epoch: int = 0  # this process's first epoch (0: a fresh run)
    record: RunConfig | None = None  # config.json, written with the checkpoints


def _check(train_ds: Dataset, data: Path, model_name: str, train_cfg: TrainConfig) -> None:
    if len(train_ds) < train_cfg.batch_size:
        raise InputError(store_dir(data, "train"), f"only {len(train_ds)} samples, fewer than one batch")
    if train_cfg.context_warmup > 0 and model_name in JOINT:
        raise InputError("--context-warmup", "joint models need their context (candidates) from the first step")
    if train_cfg.scene_wta > 0 and model_name not in JOINT:
        raise InputError("--scene-wta", f"only joint models predict scenes, not {model_name}")


def _start_or_resume(run: _Run, out: Path, resume: bool) -> tuple[int, float, int, Budget]:
    """(first epoch, best val minFDE, its epoch, clock) from RUN/last.pt, or a fresh start."""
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
        except ValueError as err:  # e.g. resumed with another --context-restart than it was trained with
            raise InputError(last, f"its optimiser state does not fit this run's settings ({err}); resume with "
                             "the options it was started with") from None
        run.sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"])
        run.context_start = state.get("context_start")
        if run.world.main:
            console.print(f"resuming {out} after epoch {state['epoch'] + 1}")
        clock = Budget(state["spent_s"], state["cpu_s"])
        return state["epoch"] + 1, state["best"], state["best_epoch"], clock
    if run.world.main and resume:
        console.print(labelled("warning:", "yellow", f"nothing to resume in {out}; starting fresh"))
    # A folder's old run (--overwrite) stays whole until this run's first epoch replaces its files.
    return 0, float("inf"), -1, Budget()


def _initialise(run: _Run, out: Path, init: Path | None, fresh: bool) -> dict | None:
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


def _learning_rate(cfg: TrainConfig, progress: float) -> float | None:
    """The cosine schedule's lr at ``progress`` (0..1) of the run; None: the plateau rule decides."""
    if cfg.schedule != "cosine":
        return None
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def _set_learning_rates(run: _Run, progress: float) -> None:
    """Every parameter group's lr at ``progress``: the run's cosine, and for the context group
    (``TrainConfig.context_restart``) the cosine begun afresh where the context began."""
    lr = _learning_rate(run.cfg, progress)
    if lr is None:
        return
    for group in run.opt.param_groups:
        group["lr"] = lr
        if group.get("context") and run.context_start is not None and run.context_start < 1.0:
            fresh = (progress - run.context_start) / (1.0 - run.context_start)
            group["lr"] = _learning_rate(run.cfg, fresh)


def _train_epoch(run: _Run, epoch: int, clock: Budget) -> tuple[int, dict[str, float], bool]:
    """One epoch (or until the budget ends): (steps, summed losses, stopped by the budget)."""
    cfg = run.cfg
    train_ds, net = run.train_ds, run.net
    sampler = epoch_batches(train_ds, cfg.batch_size, cfg.seed, epoch, run.world)
    loader = DataLoader(train_ds, batch_sampler=sampler, collate_fn=identity_collate)
    run.model.train()
    sums = {"loss": 0.0, "reg": 0.0, "cls": 0.0}
    steps = 0
    t_epoch = time.perf_counter()
    with progress_bar(disable=not run.world.main) as bar:
        of = "" if cfg.epochs >= BUDGET_EPOCHS else f"/{cfg.epochs}"
        task = bar.add_task(f"epoch {epoch + 1}{of}", total=len(sampler), rate="")
        for batch in loader:
            batch = batch.to(run.device)
            progress = max(run.done_steps / run.total_steps, clock.used())
            if cfg.warming_up(progress, run.done_steps / run.steps_per_epoch):
                batch = batch.target_only()
            elif run.context_start is None:
                run.context_start = progress
            _set_learning_rates(run, progress)
            loss, info = _batch_loss(run, net, batch)
            run.opt.zero_grad()
            loss.backward()
            check_step(run.model, info["loss"], epoch, steps + 1)
            run.opt.step()
            steps += 1
            run.done_steps += 1
            run.seen += len(batch.future)
            for k in sums:
                sums[k] += info[k]
            rate = steps * cfg.batch_size / (time.perf_counter() - t_epoch)
            bar.update(task, advance=1, rate=f"loss {info['loss']:.3f}, {rate:.0f} {run.unit}/s")
            if any_rank(clock.used() > 1.0, run.world):
                return steps, sums, True
    return steps, sums, False


def _batch_loss(run: _Run, net: torch.nn.Module, batch: Batch
                ) -> tuple[torch.Tensor, dict[str, float]]:
    """The training loss of a batch through ``net``: each target's best mode, or with
    ``scene_wta`` partly the scene's."""
    pred, logits, _ = net(batch)
    if run.cfg.scene_wta:
        return joint_wta_loss(pred, logits, batch.future, batch.scene, run.cfg.beta, run.cfg.scene_wta)
    return wta_loss(pred, logits, batch.future, run.cfg.beta)


@dataclass
class _Best:
    """The best validation so far: its minFDE and epoch (1-based; -1: none yet)."""

    min_fde: float = float("inf")
    epoch: int = -1


def _build(data: Path, model_name: str, model_cfg: ModelConfig, train_cfg: TrainConfig, device: str,
           world: World) -> tuple[_Run, Dataset | None]:
    """The model, its optimiser and schedule, and the train and val datasets (val: None without one)."""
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
    opt = make_optimizer(model, train_cfg.lr, train_cfg.context_restart and train_cfg.context_warmup > 0)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="min", factor=train_cfg.lr_factor,
                                                       patience=train_cfg.patience - 1, threshold=1e-3)
    steps_per_epoch = len(train_ds) // world.size // train_cfg.batch_size
    run = _Run(model, net, opt, sched, train_ds, train_cfg, device, world,
               "scenes" if model_name in JOINT else "samples", steps_per_epoch * train_cfg.epochs,
               model_cfg=model_cfg, steps_per_epoch=steps_per_epoch)
    return run, val_ds


def _run_record(run: _Run, out: Path, data: Path, model_name: str, init_record: dict | None, fresh: bool
                ) -> RunConfig:
    """config.json: what was trained, on what, how; written with each epoch's checkpoints (so a
    folder's old run, replaced with --overwrite, stays whole until the new one has weights). A
    fresh run draws the id its checkpoints carry; a resumed one keeps its own."""
    run_id = uuid.uuid4().hex[:16] if fresh or not (out / "config.json").is_file() else RunConfig.load(out).run_id
    return RunConfig(model_name, run.model_cfg, run.cfg, str(Path(data).resolve()), run.device, run.world.size,
                     torch.get_num_threads(), init_record, run_id)


def _end_epoch(run: _Run, out: Path, epoch: int, row: dict, val_ds: Dataset | None, val_idx: np.ndarray | None,
               best: _Best, clock: Budget, board) -> None:
    """Fresh BatchNorm statistics, validation, the plateau rule, best.pt and last.pt, the log row."""
    cfg = run.cfg
    kept = stopped(epoch)
    check_weights(run.model.state_dict(), f"epoch {epoch + 1}", kept)
    module, train_ds, val_ds = _end_of_epoch_sets(run, val_ds)
    refresh_batchnorm(module, train_ds, max(cfg.batch_size, 32), seed=cfg.seed * 1000 + epoch)
    # Every rank validates the same subset with the same weights, so plateau decisions agree.
    improved = val_ds is None
    if val_ds is not None:
        try:
            val = validate(run.model, val_ds, val_idx, run.device)
        except InputError:  # the model's answers are not finite
            raise NonFiniteTraining(f"epoch {epoch + 1}", f"validation is not finite: {kept}") from None
        row |= {f"val_{k}": v for k, v in val.items()}
        if cfg.schedule == "plateau":
            run.sched.step(val["minFDE"])
        improved = val["minFDE"] < best.min_fde
        best.min_fde = min(best.min_fde, val["minFDE"])
    if improved:
        best.epoch = epoch + 1
    if not run.world.main:
        return
    run_id = run.record.run_id
    with weights_lock(out, shared=False):
        run.record.save(out)
        if improved:
            save_checkpoint({"model": run.model.state_dict(), "epoch": epoch, "run_id": run_id}, out / "best.pt")
        save_checkpoint({"model": run.model.state_dict(), "optimizer": run.opt.state_dict(),
                         "scheduler": run.sched.state_dict(), "epoch": epoch, "best": best.min_fde,
                         "best_epoch": best.epoch, "rng": torch.get_rng_state(), "spent_s": clock.wall_s(),
                         "cpu_s": clock.cpu_s(), "context_start": run.context_start, "run_id": run_id},
                        out / "last.pt")
    log_epoch(out, row, board, fresh=epoch == run.first_epoch == 0)


def _end_of_epoch_sets(run: _Run, val_ds: Dataset | None) -> tuple[torch.nn.Module, Dataset, Dataset | None]:
    """The module whose BatchNorm is refreshed, on which train dataset, and the val dataset, at an
    epoch's end.

    While the context warm-up of a StarNet with ``context_residual`` lasts (no step with context
    yet), its context adds exactly 0, so target-only batches give the same statistics and the
    same predictions at a fraction of the cost (benchmarks/step_cost.py --epoch-end).
    """
    warming = run.context_start is None and run.cfg.context_warmup > 0
    if not (warming and run.model_cfg.context_residual and isinstance(run.model, StarNet)):
        return run.model, run.train_ds, val_ds
    return run.model, TargetOnlyDataset(run.train_ds), None if val_ds is None else TargetOnlyDataset(val_ds)


def _fit(data: Path, out: Path, model_name: str, model_cfg: ModelConfig, train_cfg: TrainConfig, device: str,
         resume: bool, world: World, init: Path | None) -> FitReport:
    """Build, start or resume, then one epoch after another until the epochs or the budget end."""
    run, val_ds = _build(data, model_name, model_cfg, train_cfg, device, world)
    if val_ds is None and world.main:
        console.print(labelled("warning:", "yellow", f"{store_dir(data, 'val')}: no val split in this data (no "
                               "recording fell into it); training without validation, best.pt is the last epoch"))
    out.mkdir(parents=True, exist_ok=True)
    start_epoch, best_fde, best_epoch, clock = _start_or_resume(run, out, resume)
    best = _Best(best_fde, best_epoch)
    clock.budget, clock.cpu_budget = train_cfg.time_budget_min * 60.0, train_cfg.cpu_budget_min * 60.0
    run.done_steps = start_epoch * run.steps_per_epoch
    run.first_epoch = start_epoch
    run.record = _run_record(run, out, data, model_name, _initialise(run, out, init, fresh=start_epoch == 0),
                             fresh=start_epoch == 0)
    val_idx = val_indices(len(val_ds), train_cfg.max_val_samples, train_cfg.seed) if val_ds else None
    board = tensorboard(out) if world.main else None
    # A run resumed after its budget was spent has nothing left to do (and must not train a step).
    spent_already = start_epoch > 0 and clock.used() >= 1.0
    train_time, by_budget, epoch = 0.0, spent_already, start_epoch - 1
    for epoch in range(start_epoch, start_epoch if spent_already else train_cfg.epochs):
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
