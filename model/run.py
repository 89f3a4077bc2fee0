"""A trained run folder: its config and best weights, loaded safely (weights_only=True)."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from model.config import RETIRED_SETTINGS, ModelConfig, TrainConfig
from model.finite import check_weights
from model.registry import build_model
from pipeline.errors import InputError
from pipeline.infra.lock import weights_lock
from pipeline.infra.store import write_bytes_atomically


def save_checkpoint(obj: dict, path: Path) -> None:
    """``torch.save`` to memory, then to a temporary sibling and an atomic rename: a kill
    mid-write leaves the previous checkpoint, never a truncated one, and a full disk is an
    OSError naming the file (torch's own writer reports it as an opaque RuntimeError)."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    write_bytes_atomically(Path(path), buffer.getvalue())


def load_checkpoint(path: Path, device: str = "cpu", remedy: str = "train the run again",
                    raw: bytes | None = None) -> dict:
    """A checkpoint's contents (weights_only: tensors and plain values, never code), or one line
    naming the file and ``remedy`` when it is corrupt or not a checkpoint (``raw``: the file's
    bytes, already read)."""
    try:
        state = torch.load(path if raw is None else io.BytesIO(raw), weights_only=True, map_location=device)
    except Exception as err:  # truncated, foreign or hostile files all end here, without a traceback
        raise InputError(path, f"not a readable StarNet checkpoint ({type(err).__name__}); {remedy}") from None
    if not isinstance(state, dict) or "model" not in state:
        raise InputError(path, f"not a StarNet checkpoint (no model weights); {remedy}")
    return state


def load_weights(model: nn.Module, weights: dict, source: Path, fitting: str, remedy: str) -> None:
    """``weights`` into ``model``, or one line naming ``source`` when they are another model's
    (names or shapes); ``fitting`` names what they should fit."""
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        lines = str(err).splitlines()
        first = (lines[1] if len(lines) > 1 else lines[0]).strip()
        raise InputError(source, f"does not fit {fitting} ({first}); {remedy}") from None


def _settings(cls: type, values: object, what: str, source: Path) -> object:
    """A ModelConfig or TrainConfig from its config.json entry: JSON lists back to tuples, settings
    the entry lacks (a run of an older starnet) at their defaults, unknown ones refused."""
    if not isinstance(values, dict):
        raise InputError(source, f"not a 'starnet fit' config (no {what})")
    for key, off in RETIRED_SETTINGS.items():
        if key in values and values[key] == off:  # a lever whose code is gone, left off: nothing to build
            values = {k: v for k, v in values.items() if k != key}
        elif key in values:
            raise InputError(source, f"trained with {key}={values[key]!r}, a lever this starnet no longer has "
                             "(measured and not adopted, benchmarks/README.md); train it again")
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        kind = what.split("_")[0]
        raise InputError(source, f"{kind} setting {unknown[0]!r} is unknown to this starnet (a newer run?)")
    try:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
    except (TypeError, ValueError, InputError) as err:
        raise InputError(source, f"{what} does not hold valid settings ({err})") from None


@dataclass(frozen=True)
class RunConfig:
    """RUN/config.json: what ``starnet fit`` trained, on what data, and how."""

    model: str  # a registry name (--model)
    model_config: ModelConfig  # as built (history from the store)
    train_config: TrainConfig
    data: str  # the staged data folder, absolute
    device: str = "cpu"
    world_size: int = 1
    threads: int = 0  # torch intra-op threads of the run
    init: dict | None = None  # WarmStart.record() of a warm-started run
    run_id: str = ""  # written into every checkpoint of this run, so weights of another run are recognised

    def save(self, run: Path) -> None:
        """Write RUN/config.json atomically."""
        write_bytes_atomically(Path(run) / "config.json", json.dumps(dataclasses.asdict(self), indent=1).encode())

    @classmethod
    def load(cls, run: Path) -> RunConfig:
        """A run folder's config.json, or one line naming it when it is missing, not JSON or not a
        'starnet fit' config (no model, no model settings, settings this version does not know)."""
        source = Path(run) / "config.json"
        if not source.is_file():
            raise InputError(source, "missing: not a 'starnet fit' run folder")
        try:
            raw = json.loads(source.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise InputError(source, f"corrupt ({err}); train the run again") from None
        if not isinstance(raw, dict) or not isinstance(raw.get("model"), str) or not isinstance(raw.get("data"), str):
            raise InputError(source, "not a 'starnet fit' config (no model or data)")
        unknown = sorted(set(raw) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise InputError(source, f"entry {unknown[0]!r} is unknown to this starnet (a newer run?)")
        model_config = _settings(ModelConfig, raw.get("model_config"), "model_config", source)
        train_config = _settings(TrainConfig, raw.get("train_config", {}), "train_config", source)
        return cls(**(raw | {"model_config": model_config, "train_config": train_config}))


#: The files by which a folder holds a run (a fresh fit into it would replace them).
RUN_FILES = ("config.json", "last.pt", "best.pt", "metrics.csv")


def check_run_folder(out: Path, data: Path, model_name: str, resume: bool, overwrite: bool) -> None:
    """A fresh fit never replaces a run unasked, and a resumed one continues what it was: the
    same model on the same data (config.json's record of epoch 1 is never rewritten)."""
    held = [name for name in RUN_FILES if (out / name).exists()]
    if not held:
        return
    if resume and overwrite:
        raise InputError("--resume --overwrite", "choose one: continue the run or replace it")
    if not resume and not overwrite:
        raise InputError(out, f"holds a run ({', '.join(held)}): --resume continues it, --overwrite replaces it "
                              "(its files stay until the new run writes its own), or choose another --out")
    if not resume or not (out / "last.pt").is_file() or not (out / "config.json").is_file():
        return
    config = RunConfig.load(out)
    if config.model != model_name:
        raise InputError(out, f"holds a {config.model} run; resume it with --model {config.model} "
                              f"(not {model_name}), or --overwrite to train {model_name} there")
    here = str(Path(data).resolve())
    if config.data != here:
        raise InputError(out, f"was trained on {config.data}; resume it with --data {config.data} (not {here}), "
                              "or --overwrite to train on other data")


@dataclass(frozen=True)
class LoadedRun:
    """A run as loaded at one moment: its model (best weights, eval mode), its config and the
    sha256 of the very bytes the weights came from (what a predictions manifest records)."""

    model: nn.Module
    config: RunConfig
    weights_sha256: str


def load_run(run: Path, device: str = "cpu") -> tuple[nn.Module, RunConfig]:
    """A finished run's model (its best weights, eval mode) and its config.

    >>> model, config = starnet.load_run(run)
    >>> config.model, model.training
    ('starnet', False)
    """
    loaded = load_run_weights(run, device)
    return loaded.model, loaded.config


def load_run_weights(run: Path, device: str = "cpu") -> LoadedRun:
    """:func:`load_run` with the fingerprint of the weights it loaded. config.json and best.pt are
    read under the run's shared weights lock (``fit`` writes them under it alone), and refused in
    one line when best.pt was written by another run or holds non-finite weights."""
    run = Path(run)
    weights = run / "best.pt"
    with weights_lock(run, shared=True):
        config = RunConfig.load(run)
        if not weights.is_file():
            raise InputError(weights, "missing: not a finished 'starnet fit' run folder")
        raw = weights.read_bytes()
    state = load_checkpoint(weights, device, raw=raw)
    if config.run_id and state.get("run_id") != config.run_id:
        theirs = state.get("run_id") or "none"
        raise InputError(weights, f"was written by another run (its run id {theirs}, this folder's config.json "
                                  f"says {config.run_id}): its figures would be another run's; use that run's folder")
    check_weights(state["model"], weights, "train the run again (a lower --lr)")
    model = model_from_config(config, run / "config.json").to(device)
    load_weights(model, state["model"], weights, "the run's config.json", "train the run again")
    model.eval()
    return LoadedRun(model, config, hashlib.sha256(raw).hexdigest())


def model_from_config(config: RunConfig, source: Path | str = "config.json") -> nn.Module:
    """A fresh (untrained) model of a run's config (``source`` names it in errors)."""
    try:
        return build_model(config.model, config.model_config)
    except (TypeError, ValueError) as err:
        raise InputError(source, f"model settings do not build a model ({err})") from None


@dataclass(frozen=True)
class WarmStart:
    """What ``fit --init RUN`` took from another run's best checkpoint."""

    run: str
    checkpoint_sha256: str
    loaded: tuple[str, ...]  # tensors of the model set from the checkpoint
    new: tuple[str, ...]  # tensors that keep their fresh initialisation

    def record(self) -> dict:
        """The config.json entry of a warm-started run."""
        return {"run": self.run, "checkpoint_sha256": self.checkpoint_sha256, "loaded": len(self.loaded),
                "new": list(self.new)}


def warm_start(model: nn.Module, init: Path) -> WarmStart:
    """Set every tensor of ``model`` whose name and shape match RUN/best.pt (``init``); the rest
    keep their initialisation. Refuses a checkpoint that matches nothing or whose sizes differ."""
    weights = Path(init) / "best.pt"
    if not weights.is_file():
        raise InputError(weights, "missing: --init takes a finished 'starnet fit' run folder")
    raw = weights.read_bytes()
    state = load_checkpoint(weights, remedy="--init needs a finished run", raw=raw)["model"]
    check_weights(state, weights, "--init needs a run whose weights are finite")
    own = model.state_dict()
    for name, tensor in own.items():
        if name in state and state[name].shape != tensor.shape:
            raise InputError(weights, f"{name} is {tuple(state[name].shape)} there and {tuple(tensor.shape)} here: "
                                      "the runs' sizes differ (--size, --track-encoder)")
    loaded = tuple(k for k in own if k in state)
    if not loaded:
        raise InputError(weights, "no tensor of it matches this model (another model family)")
    model.load_state_dict(own | {k: state[k] for k in loaded})
    return WarmStart(str(Path(init).resolve()), hashlib.sha256(raw).hexdigest()[:16], loaded,
                     tuple(k for k in own if k not in state))


def run_data(run: Path, data: Path | None) -> Path:
    """``data``, or where ``run`` was trained (its config.json's data): what evaluate, plot, predict
    and export read when --data is not given."""
    if data is not None:
        return Path(data)
    trained_on = Path(RunConfig.load(run).data)
    if not trained_on.is_dir():
        raise InputError(Path(run) / "config.json", f"trained on {trained_on}, which is not there now; "
                         "name the data with --data")
    return trained_on
