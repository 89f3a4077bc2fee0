"""Non-finite numbers (NaN, inf) are never reported as results (docs/reliability.md, "Finite results").

Weights are checked where a run is loaded and outputs where a model answers, so evaluate,
predict, export, plot and animate all refuse the same way, in one line, before they print or
write anything derived from such numbers.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from pipeline.errors import InputError


def nonfinite_tensors(state: dict[str, torch.Tensor]) -> list[str]:
    """Names of the floating-point tensors of a state dict that hold a NaN or an infinity."""
    return [name for name, t in state.items()
            if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all())]


def check_weights(state: dict[str, torch.Tensor], source: str | Path, remedy: str) -> None:
    """One line naming ``source`` and its first non-finite tensor, when it has one."""
    bad = nonfinite_tensors(state)
    if bad:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise InputError(source, f"holds non-finite weights (NaN or inf in {bad[0]}{more}); {remedy}")


def check_outputs(source: str | Path, *outputs: torch.Tensor) -> None:
    """One line naming ``source`` when any of the model's outputs is not finite."""
    for out in outputs:
        if out.numel() and not bool(torch.isfinite(out).all()):
            raise InputError(source, "the model's outputs are not finite (NaN or inf): its numbers would be "
                                     "meaningless; train the run again (a lower --lr)")


class NonFiniteTraining(InputError):
    """Training met a NaN or an infinity: the run stops, its checkpoints keep the last finite epoch."""


def check_step(model: torch.nn.Module, loss: float, epoch: int, step: int) -> None:
    """Stop training at the first non-finite loss or gradient, before the optimiser spreads it
    into the weights. The gradients' total norm is one fused pass over them (about 1 % of a step)."""
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    norm = float(torch.nn.utils.get_total_norm(grads)) if grads else 0.0
    if math.isfinite(loss) and math.isfinite(norm):
        return
    what = "loss" if not math.isfinite(loss) else "gradient"
    raise NonFiniteTraining(f"epoch {epoch + 1}, step {step}", f"the {what} is not finite: {stopped(epoch)}")


def stopped(epoch: int) -> str:
    """What a run stopped for a non-finite number in epoch ``epoch`` (0-based) keeps."""
    kept = f"keeps epoch {epoch}'s checkpoints, the last finite ones" if epoch else "has no checkpoint yet"
    return f"training stopped; the run folder {kept}; lower --lr and train again"
