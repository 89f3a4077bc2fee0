"""A trained run folder: its config and best weights, loaded safely (weights_only=True)."""

from __future__ import annotations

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


def load_run(run: Path, device: str = "cpu") -> tuple[nn.Module, dict]:
    run = Path(run)
    cfg_file, weights = run / "config.json", run / "best.pt"
    for f in (cfg_file, weights):
        if not f.is_file():
            raise InputError(f, "missing: not a finished 'starnet fit' run folder")
    config = json.loads(cfg_file.read_text())
    model = model_from_config(config).to(device)
    model.load_state_dict(load_checkpoint(weights, device)["model"])
    model.eval()
    return model, config


def model_from_config(config: dict) -> nn.Module:
    """A fresh (untrained) model of a run's config.json."""
    # JSON turns the config's tuples into lists; settings a run's config lacks take their defaults.
    mc = {k: tuple(v) if isinstance(v, list) else v for k, v in config["model_config"].items()}
    return build_model(config["model"], ModelConfig(**mc))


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
