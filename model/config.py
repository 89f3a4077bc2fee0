"""Every size and training setting of the models, in one typed place (defaults: the paper's)."""

from __future__ import annotations

import math
from dataclasses import Field, dataclass, field, fields, replace
from typing import Literal, get_args, get_origin, get_type_hints

from pipeline.errors import InputError

#: StarNet's star graph edges (``ModelConfig.star_edges``).
StarEdges = Literal["directed", "undirected"]
#: The track encoder of the other agents (``ModelConfig.track_encoder``).
TrackEncoder = Literal["actornet", "mlp"]


def _check_choice(name: str, value: object, choices: object) -> None:
    """A category setting is one of its Literal's values (checked once, where configs are built)."""
    allowed = get_args(choices)
    if value not in allowed:
        raise InputError(f"--set {name}", f"unknown value {value!r}: one of {', '.join(allowed)}")


@dataclass(frozen=True)
class Lever:
    """What makes a config field a lever, a setting ``starnet fit --set KEY=VALUE`` reaches: its
    one line of help and the range its value must be in (a Literal field: one of its values)."""

    help: str
    low: float | None = None  # at least
    high: float | None = None  # at most
    above: float | None = None  # more than

    def check(self, key: str, value: object) -> None:
        where = f"--set {key}"
        if isinstance(value, bool) or not isinstance(value, int | float):
            return
        if not math.isfinite(value):
            raise InputError(where, f"must be a finite number, not {value}")
        if self.low is not None and value < self.low:
            raise InputError(where, f"must be {self.low:g} or more, not {value}")
        if self.high is not None and value > self.high:
            raise InputError(where, f"must be at most {self.high:g}, not {value}")
        if self.above is not None and value <= self.above:
            raise InputError(where, f"must be more than {self.above:g}, not {value}")


def lever(default: object, help: str, **bounds: float) -> Field:
    """A config field that is a lever: its default, help and range, declared once, with the field."""
    return field(default=default, metadata={"lever": Lever(help, **bounds)})


def lever_fields(config: type) -> list[tuple[str, Lever]]:
    """(name, Lever) of each lever of a config dataclass, in field order."""
    return [(f.name, f.metadata["lever"]) for f in fields(config) if "lever" in f.metadata]


def _check_levers(config: object) -> None:
    """Every lever of ``config`` within its range, a category one of its values (where configs are built)."""
    hints = get_type_hints(type(config))
    for name, spec in lever_fields(type(config)):
        value = getattr(config, name)
        if get_origin(hints[name]) is Literal:
            _check_choice(name, value, hints[name])
        spec.check(name, value)


@dataclass(frozen=True)
class ModelConfig:
    d_track: int = 128  # z: position-track embeddings, graph nodes
    d_action: int = 64  # w: action-track embedding
    #: channels of the track encoders' three temporal scales (LaneGCN's ActorNet: 32, 64, 128)
    track_widths: tuple[int, int, int] = (32, 64, 128)
    heads: int = 8  # GAT and MHA heads
    gat_layers: int = 2
    decoder_widths: tuple[int, int] = (512, 256)
    gru_hidden: int = lever(512, "width of the decoder's GRU", low=1)
    gru_layers: int = lever(2, "layers of the decoder's GRU", low=1)
    modes: int = lever(3, "predicted modes m", low=1)
    future: int = 30
    max_accel: float = 8.0  # m/s^2, bound of predicted accelerations
    max_steer: float = math.pi / 4
    use_map: bool = True  # ablations: False masks the polylines out
    use_neighbours: bool = True  # False masks the other agents out
    joint_mask: bool = True  # joint-StarNet: False is the no-mask ablation
    #: Star graph edges: "directed" (the paper: vectors -> centre only) or "undirected" (centre
    #: <-> vectors, the other reading of docs/design.md §8; it measured 2-2.5 % worse).
    star_edges: StarEdges = lever("directed", "directed (vectors -> centre, the paper's) or undirected")
    #: Not in the paper (off: the paper's form; on in the cpu recipe, where it measured better
    #: warm-started, benchmarks/README.md): joint-StarNet adds the Joint MHA's output to z^k_k,
    #: with the output projection zero-initialised, so a Joint MHA warm-started on a trained
    #: StarNet starts as the identity instead of scrambling what the decoder reads.
    joint_residual: bool = lever(False, "joint-StarNet adds the Joint MHA's output to z^k_k")
    #: Not in the paper (off by default): the decoder also sees the target's current speed and
    #: length, the two numbers the kinematic layer integrates its actions from, instead of
    #: having to recover them from the track embedding.
    decoder_state: bool = lever(False, "the decoder also reads the target's speed and length")
    #: Not in the paper (0: all): StarNet (and joint-StarNet) read only the first ``map_chunks``
    #: of a sample's stored map chunks and the first ``neighbours`` of its other agents. Both
    #: are stored nearest first (a joint model's candidates outside the context after it, always
    #: kept), so a cap drops the farthest context, and the map's star graphs are most of a
    #: training step's CPU.
    map_chunks: int = lever(0, "StarNet reads the nearest N map chunks (0: all)", low=0)
    neighbours: int = lever(0, "StarNet reads the nearest N other agents (0: all)", low=0)
    #: Hidden layers of the map-less ``mlp`` baseline, and the past steps it reads (the store's
    #: SampleConfig.history; ``fit`` sets it from the store).
    mlp_widths: tuple[int, int] = (256, 256)
    history: int = 25
    #: "actornet" (the paper's 1D CNN) or "mlp" (not in the paper: one hidden layer of twice the
    #: widest track channel over the flattened track; a fraction of the CPU per track).
    track_encoder: TrackEncoder = lever("actornet", "the agents' track encoder: actornet (the paper's) or mlp")
    #: Not in the paper (off: the paper's form): the decoder reads the target's own embedding plus
    #: the map-dependent MHA's reading of the rest (its other tokens only; 0 where there is none,
    #: and everywhere at initialisation), so the context adds to what the target's past says
    #: instead of replacing it, and a context warm-up step skips the map and the MHA altogether.
    context_residual: bool = lever(False, "the decoder adds the context's reading to the target's")

    def __post_init__(self) -> None:
        _check_levers(self)


#: The learning-rate rules of ``TrainConfig.schedule``.
Schedule = Literal["plateau", "cosine"]


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-4
    lr_factor: float = lever(0.2, "plateau schedule: the lr's factor when it drops", above=0, high=1)
    patience: int = lever(2, "plateau schedule: epochs without gain before the lr drops", low=1)
    #: "plateau" (the paper's: x lr_factor after `patience` epochs without improvement) or
    #: "cosine" (anneals per step to 0 over the epochs or the time budget, whichever ends first;
    #: what a fixed CPU budget wants, since a plateau schedule rarely fires within a few epochs).
    schedule: Schedule = lever("plateau", "plateau (x0.2 after 2 epochs without gain) or cosine")
    beta: float = lever(1.0, "weight of the mode classification loss", low=0)
    seed: int = 0
    time_budget_min: float = 0.0  # wall-clock minutes; 0: no limit
    #: CPU minutes of this process (all its threads); 0: no limit. Unlike wall time it does not
    #: shrink when other work shares the machine, so budgets compare across runs.
    cpu_budget_min: float = 0.0
    max_val_samples: int = lever(0, "validate on a fixed random subset this big (0: all)", low=0)
    #: Not in the paper: the first share of the run (of its epochs or budget, as the cosine
    #: schedule counts it) trains on the target's own past, map and neighbours masked out,
    #: at a fraction of a full step's CPU; then on whole samples.
    context_warmup: float = lever(0.0, "share of the run on the target's own past alone (StarNet)", low=0, high=1)
    #: Not in the paper: the warm-up ends after this many epochs even where its share of a long
    #: budget runs on (0: no cap). The target's own past plateaus within tens of epochs, and
    #: every warm-up epoch is one the context phase does not get.
    context_warmup_epochs: float = lever(0.0, "end that warm-up after N epochs at most (0: no cap)", low=0)
    #: Not in the paper: with a context warm-up and the cosine schedule, the parameters that only
    #: the context uses (untrained when the warm-up ends) run the cosine afresh from ``lr`` over
    #: the rest of the run, while the rest keep the run's schedule.
    context_restart: bool = lever(False, "the context's parameters restart the cosine after it")
    #: Not in the paper: joint models learn this share of their loss with one mode per scene (the
    #: index whose summed ADE over the scene's agents is least, as minJointADE chooses) instead of
    #: each agent's own best (model/training/losses.py; 0: the paper's per-agent loss, 1: the scene's only).
    scene_wta: float = lever(0.0, "joint: loss share with one mode per scene (cpu: 0.5)", low=0, high=1)
    #: Not in the paper (0: plain Adam, the paper's): Adam's decoupled weight decay (AdamW; each
    #: step shrinks the weights by lr x weight_decay). The cpu recipe's 0.05 measured ahead of 0 on
    #: seen and unseen scenarios at 10, 30 and 120 CPU-minutes, behind (inside the spread) at 5
    #: (benchmarks/README.md, "Learning per CPU-second").
    weight_decay: float = lever(0.0, "AdamW's decoupled weight decay (0: Adam)", low=0)

    def __post_init__(self) -> None:
        _check_levers(self)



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
                              context_warmup=0.5, context_warmup_epochs=20, context_restart=True,
                              weight_decay=0.05),
                  threads=1, joint_scene_wta=0.5),
    "paper": Recipe(SIZES["paper"], TrainConfig(), threads=0),
}


#: Epochs of `starnet demo`'s StarNet: about a CPU-minute on a laptop core, and the same figures
#: every time (a CPU budget would end at another step on a busier machine).
DEMO_EPOCHS = 50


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


#: Settings of levers measured and not adopted, whose code is gone (benchmarks/README.md, "Tried
#: and not kept"): a run's config.json that holds one at its off value still loads.
RETIRED_SETTINGS: dict[str, object] = {"decoder_head": "gru", "target_encoder": "shared", "neighbour_loss": 0.0,
                                       "frozen_epochs": 0, "ema": 0.0, "endpoint_loss": 0.0}


#: The one lever that is not a field: ``--set size=NAME`` sets every field of SIZE_FIELDS.
SIZE_LEVER = ("size", "model widths: paper or fast (half widths, one GRU layer)")


def levers() -> list[tuple[str, str]]:
    """(key, help) of everything ``--set`` reaches (``--set help`` lists it with each recipe's
    value): size, then the fields declared with :func:`lever`. The settings with an option of
    their own (--epochs, --lr, --no-map, ...) and those the data fixes (history, future) are not levers."""
    return [SIZE_LEVER, *((name, spec.help) for config in (ModelConfig, TrainConfig)
                          for name, spec in lever_fields(config))]


def parse_levers(pairs: list[str]) -> tuple[str | None, dict[str, object], dict[str, object]]:
    """``--set KEY=VALUE`` pairs -> (size, ModelConfig settings, TrainConfig settings), every value
    parsed as its field's type; an unknown key or a value of the wrong type is one line."""
    known = {key for key, _ in levers()}
    model_types, train_types = get_type_hints(ModelConfig), get_type_hints(TrainConfig)
    size, model, train = None, {}, {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError("--set", f"{pair!r} is not KEY=VALUE (`--set help` lists the keys)")
        if key not in known:
            hint = f"; {key!r} was measured and not adopted (benchmarks/README.md)" if key in RETIRED_SETTINGS else ""
            raise InputError("--set", f"unknown key {key!r} (`--set help` lists the keys){hint}")
        if key == "size":
            if text not in SIZES:
                raise InputError("--set size", f"unknown size {text!r}: one of {', '.join(SIZES)}")
            size = text
        elif key in model_types:
            model[key] = _parse_value(key, text, model_types[key])
        else:
            train[key] = _parse_value(key, text, train_types[key])
    return size, model, train


_TRUE, _FALSE = ("true", "on", "yes", "1"), ("false", "off", "no", "0")


def _parse_value(key: str, text: str, kind: object) -> object:
    """``text`` as a value of the field type ``kind`` (bool, int, float, a Literal, a tuple of ints);
    its range is the config's to check (:class:`Lever`)."""
    where = f"--set {key}"
    text = text.strip()
    if kind is bool:
        if text.lower() not in _TRUE + _FALSE:
            raise InputError(where, f"{text!r} is not true or false")
        return text.lower() in _TRUE
    if get_origin(kind) is Literal:
        _check_choice(key, text, kind)
        return text
    try:
        if kind is int:
            return int(text)
        if kind is float:
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
    except ValueError:
        raise InputError(where, f"{text!r} is not a finite {getattr(kind, '__name__', kind)}") from None
    raise InputError(where, f"cannot be set from the command line ({kind})")


def lever_table(recipes: dict[str, Recipe]) -> str:
    """``starnet fit --set help``: each key, its type and its value in every recipe."""
    rows = [("key", *recipes, "what it sets")]
    for key, help_line in levers():
        values = []
        for recipe in recipes.values():
            if key == "size":
                values.append(next((n for n, c in SIZES.items() if c.d_track == recipe.model.d_track), "?"))
                continue
            config = recipe.model if key in {f.name for f in fields(ModelConfig)} else recipe.train
            value = getattr(config, key)
            values.append(str(value).lower() if isinstance(value, bool) else str(value))
        rows.append((key, *values, help_line))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=False)) + "  " + row[-1]
                     for row in rows)
