"""Non-finite numbers (NaN, inf) are never reported as results (docs/design.md, "Finite results").

Weights are checked where a run is loaded and outputs where a model answers, so evaluate,
predict, export, plot and animate all refuse the same way, in one line, before they print or
write anything derived from such numbers.
"""

from __future__ import annotations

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
