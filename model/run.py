"""A trained run folder: its config and best weights, loaded safely (weights_only=True)."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from model.config import ModelConfig
from model.registry import build_model
from pipeline.errors import InputError
from pipeline.store import atomic_path


def save_checkpoint(obj: dict, path: Path) -> None:
    """``torch.save`` to a temporary sibling, then an atomic rename: a kill mid-write leaves the
    previous checkpoint, never a truncated one."""
    path = Path(path)
    tmp = atomic_path(path)  # the pipeline's temporary naming, so stale ones are recognised alike
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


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


def read_run_config(run: Path) -> dict:
    """A run folder's config.json, or one line naming it when it is missing, not JSON or not a
    'starnet fit' config (no model, no model settings, settings this version does not know)."""
    cfg_file = Path(run) / "config.json"
    if not cfg_file.is_file():
        raise InputError(cfg_file, "missing: not a 'starnet fit' run folder")
    try:
        config = json.loads(cfg_file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(cfg_file, f"corrupt ({err}); train the run again") from None
    if not isinstance(config, dict) or not isinstance(config.get("model"), str) \
            or not isinstance(config.get("model_config"), dict):
        raise InputError(cfg_file, "not a 'starnet fit' config (no model or model_config)")
    unknown = sorted(set(config["model_config"]) - {f.name for f in dataclasses.fields(ModelConfig)})
    if unknown:
        raise InputError(cfg_file, f"model setting {unknown[0]!r} is unknown to this starnet (a newer run?)")
    return config


def load_run(run: Path, device: str = "cpu") -> tuple[nn.Module, dict]:
    run = Path(run)
    config = read_run_config(run)
    weights = run / "best.pt"
    if not weights.is_file():
        raise InputError(weights, "missing: not a finished 'starnet fit' run folder")
    model = model_from_config(config, run / "config.json").to(device)
    try:
        model.load_state_dict(load_checkpoint(weights, device)["model"])
    except RuntimeError as err:  # names or shapes of another model
        first = str(err).splitlines()[1].strip() if len(str(err).splitlines()) > 1 else str(err)
        raise InputError(weights, f"does not fit the run's config.json ({first}); train the run again") from None
    model.eval()
    return model, config


def model_from_config(config: dict, source: Path | str = "config.json") -> nn.Module:
    """A fresh (untrained) model of a run's config.json (``source`` names it in errors)."""
    # JSON turns the config's tuples into lists; settings a run's config lacks take their defaults.
    mc = {k: tuple(v) if isinstance(v, list) else v for k, v in config["model_config"].items()}
    try:
        return build_model(config["model"], ModelConfig(**mc))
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
