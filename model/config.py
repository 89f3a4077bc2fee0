"""Every size and training setting of the models, in one typed place (defaults: the paper's)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal, get_args

from pipeline.errors import InputError


@dataclass(frozen=True)
class ModelConfig:
    d_track: int = 128  # z: position-track embeddings, graph nodes
    d_action: int = 64  # w: action-track embedding
    #: channels of the track encoders' three temporal scales (LaneGCN's ActorNet: 32, 64, 128)
    track_widths: tuple[int, int, int] = (32, 64, 128)
    heads: int = 8  # GAT and MHA heads
    gat_layers: int = 2
    decoder_widths: tuple[int, int] = (512, 256)
    gru_hidden: int = 512
    gru_layers: int = 2
    #: The decoder's head: "gru" (the paper: a GRU iterated once per mode) or "linear" (not in
    #: the paper: one linear layer from the decoder MLP's features to every mode's action track
    #: and score at once). Both feed the kinematic layer, so both stay kinematically feasible.
    decoder_head: str = "gru"
    modes: int = 3  # m
    future: int = 30
    max_accel: float = 8.0  # m/s^2, bound of predicted accelerations
    max_steer: float = math.pi / 4
    use_map: bool = True  # ablations: False masks the polylines out
    use_neighbours: bool = True  # False masks the other agents out
    joint_mask: bool = True  # joint-StarNet: False is the no-mask ablation
    #: Star graph edges: "undirected" (DESIGN 8: centre <-> vectors) or "directed" (the paper:
    #: vectors -> centre only).
    star_edges: str = "undirected"
    #: Not in the paper (off: the paper's form; on in the cpu recipe, where it measured better
    #: warm-started, benchmarks/README.md): joint-StarNet adds the Joint MHA's output to z^k_k,
    #: with the output projection zero-initialised, so a Joint MHA warm-started on a trained
    #: StarNet starts as the identity instead of scrambling what the decoder reads.
    joint_residual: bool = False
    #: Not in the paper (off by default): the decoder also sees the target's current speed and
    #: length, the two numbers the kinematic layer integrates its actions from, instead of
    #: having to recover them from the track embedding.
    decoder_state: bool = False
    #: Not in the paper (0: all): StarNet (and joint-StarNet) read only the first ``map_chunks``
    #: of a sample's stored map chunks and the first ``neighbours`` of its other agents. Both
    #: are stored nearest first (a joint model's candidates outside the context after it, always
    #: kept), so a cap drops the farthest context, and the map's star graphs are most of a
    #: training step's CPU.
    map_chunks: int = 0
    neighbours: int = 0
    #: Hidden layers of the map-less ``mlp`` baseline, and the past steps it reads (the store's
    #: SampleConfig.history; ``fit`` sets it from the store).
    mlp_widths: tuple[int, int] = (256, 256)
    history: int = 25
    #: "actornet" (the paper's 1D CNN) or "mlp" (not in the paper: one hidden layer of twice the
    #: widest track channel over the flattened track; a fraction of the CPU per track).
    track_encoder: str = "actornet"
    #: "shared" (the paper: the target's track through the same track encoder as every other
    #: agent, its actions through their own) or "mlp" (not in the paper: the target's track and
    #: actions together through the map-less ``mlp`` baseline's body, ``mlp_widths`` wide; one
    #: per sample, so a wide encoder costs little, while the other agents keep the small one).
    target_encoder: str = "shared"
    #: Not in the paper (off: the paper's form): the decoder reads the target's own embedding plus
    #: the map-dependent MHA's reading of the rest (its other tokens only; 0 where there is none,
    #: and everywhere at initialisation), so the context adds to what the target's past says
    #: instead of replacing it, and a context warm-up step skips the map and the MHA altogether.
    context_residual: bool = False


#: The learning-rate rules of ``TrainConfig.schedule``.
Schedule = Literal["plateau", "cosine"]
SCHEDULES: tuple[str, ...] = get_args(Schedule)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-4
    lr_factor: float = 0.2  # after `patience` epochs without improvement of val minFDE
    patience: int = 2
    #: "plateau" (the paper's: x lr_factor after `patience` epochs without improvement) or
    #: "cosine" (anneals per step to 0 over the epochs or the time budget, whichever ends first;
    #: what a fixed CPU budget wants, since a plateau schedule rarely fires within a few epochs).
    schedule: Schedule = "plateau"
    beta: float = 1.0  # weight of the mode classification loss
    seed: int = 0
    time_budget_min: float = 0.0  # wall-clock minutes; 0: no limit
    #: CPU minutes of this process (all its threads); 0: no limit. Unlike wall time it does not
    #: shrink when other work shares the machine, so budgets compare across runs.
    cpu_budget_min: float = 0.0
    max_val_samples: int = 0  # 0: the whole validation split each epoch
    #: Not in the paper: the first share of the run (of its epochs or budget, as the cosine
    #: schedule counts it) trains on the target's own past, map and neighbours masked out,
    #: at a fraction of a full step's CPU; then on whole samples.
    context_warmup: float = 0.0
    #: Not in the paper: the warm-up ends after this many epochs even where its share of a long
    #: budget runs on (0: no cap). The target's own past plateaus within tens of epochs, and
    #: every warm-up epoch is one the context phase does not get.
    context_warmup_epochs: float = 0.0
    #: Not in the paper: with a context warm-up and the cosine schedule, the parameters that only
    #: the context uses (untrained when the warm-up ends) run the cosine afresh from ``lr`` over
    #: the rest of the run, while the rest keep the run's schedule.
    context_restart: bool = False
    #: Not in the paper: StarNet also decodes the other targets in each sample's context (its joint
    #: co-candidates, so the data needs `sample --joint`) and adds their loss with this weight
    #: (model/neighbour_loss.py; 0: the target alone).
    neighbour_loss: float = 0.0
    #: Not in the paper: joint models learn this share of their loss with one mode per scene (the
    #: index whose summed ADE over the scene's agents is least, as minJointADE chooses) instead of
    #: each agent's own best (model/losses.py; 0: the paper's per-agent loss, 1: the scene's only).
    scene_wta: float = 0.0
    #: Not in the paper: a joint model ``--init`` from a StarNet first trains only its Joint MHA
    #: and decoder for this many epochs, on local features computed once (model/frozen.py), then
    #: the whole model (0: end to end from the first step).
    frozen_epochs: int = 0

    def __post_init__(self) -> None:
        if self.schedule not in SCHEDULES:
            raise InputError("--schedule", f"unknown schedule {self.schedule!r}: {' or '.join(SCHEDULES)}")
        if self.context_warmup_epochs < 0:
            raise InputError("--context-warmup-epochs", f"must be 0 (no cap) or more, not {self.context_warmup_epochs}")
        if self.neighbour_loss < 0:
            raise InputError("--neighbour-loss", f"must be 0 (off) or more, not {self.neighbour_loss}")
        if self.frozen_epochs < 0:
            raise InputError("--frozen-epochs", f"must be 0 (off) or more, not {self.frozen_epochs}")
        if not 0 <= self.scene_wta <= 1:
            raise InputError("--scene-wta", f"must be between 0 (the paper's loss) and 1, not {self.scene_wta}")

    def warming_up(self, progress: float, epochs_done: float) -> bool:
        """Whether a step at ``progress`` (0..1 of the run) after ``epochs_done`` epochs (fractional)
        trains on the target's own past only."""
        capped = self.context_warmup_epochs > 0 and epochs_done >= self.context_warmup_epochs
        return progress < self.context_warmup and not capped


#: Named sizes for ``starnet fit --size``: the paper's, and a faster CPU configuration
#: (half-width track encoders, embeddings and decoder, one GRU layer; see benchmarks/README.md
#: for speeds: the track encoders over every neighbour are most of a training step).
SIZES = {
    "paper": ModelConfig(),
    "fast": ModelConfig(d_track=64, d_action=32, track_widths=(16, 32, 64), decoder_widths=(256, 128),
                        gru_hidden=256, gru_layers=1),
}


@dataclass(frozen=True)
class Recipe:
    """A whole ``starnet fit`` setting: model sizes, training schedule and torch threads. Every
    option given on the command line replaces one field of the chosen recipe."""

    model: ModelConfig
    train: TrainConfig
    threads: int  # torch intra-op threads (0: torch's default, one per core)
    #: ``TrainConfig.scene_wta`` for the joint models (single-agent models have no scene loss).
    joint_scene_wta: float = 0.0


#: ``starnet fit --recipe``: ``cpu`` (the default) is the best CPU-budget recipe measured
#: (benchmarks/README.md, "Learning per CPU-second"); ``paper`` is the paper exactly (its sizes,
#: batch 8, lr 1e-4, x0.2 after two epochs without improvement, 10 epochs).
RECIPES = {
    "cpu": Recipe(replace(SIZES["fast"], decoder_state=True, map_chunks=16, neighbours=8, track_encoder="mlp",
                          joint_residual=True, context_residual=True, star_edges="directed"),
                  TrainConfig(epochs=20, batch_size=64, lr=7e-4, schedule="cosine", max_val_samples=3000,
                              context_warmup=0.5, context_warmup_epochs=20, context_restart=True),
                  threads=1, joint_scene_wta=0.5),
    "paper": Recipe(SIZES["paper"], TrainConfig(), threads=0),
}


#: A cosine recipe's epoch cap when a CPU or wall budget is given without ``--epochs``: so many
#: that the budget always ends the run first.
BUDGET_EPOCHS = 10_000


#: The fields of ModelConfig that ``--size`` sets (the rest are switches a recipe keeps).
SIZE_FIELDS = ("d_track", "d_action", "track_widths", "heads", "gat_layers", "decoder_widths", "gru_hidden",
               "gru_layers", "mlp_widths")


def apply_recipe(recipe: Recipe, size: str | None = None, threads: int | None = None,
                 model: dict[str, object] | None = None, train: dict[str, object] | None = None) -> Recipe:
    """``recipe`` with the sizes of ``size`` and every setting in ``model`` / ``train`` that is not None
    (the command line's explicit options)."""
    mc = recipe.model
    if size is not None:
        if size not in SIZES:
            raise InputError("--size", f"unknown size {size!r}: one of {', '.join(SIZES)}")
        mc = replace(mc, **{f: getattr(SIZES[size], f) for f in SIZE_FIELDS})
    mc = replace(mc, **{k: v for k, v in (model or {}).items() if v is not None})
    tc = replace(recipe.train, **{k: v for k, v in (train or {}).items() if v is not None})
    if tc.schedule == "cosine" and (tc.cpu_budget_min or tc.time_budget_min) and (train or {}).get("epochs") is None:
        # A budget given and no --epochs: the budget alone ends the run (and the cosine anneals over it).
        tc = replace(tc, epochs=BUDGET_EPOCHS)
    return replace(recipe, model=mc, train=tc, threads=recipe.threads if threads is None else threads)
