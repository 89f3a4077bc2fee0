"""Which CPU convolution kernels inference runs on, chosen by batch size.

Measured on StarNet's track encoders (benchmarks/model_speed.py, 1 thread, --size fast): with
oneDNN off torch picks NNPACK for some of the 1D convolutions, and NNPACK is the slowest choice at
every batch size (batch 4: 7.4 ms per sample against 2.5 ms); oneDNN's per-call setup only pays
from about 8 samples on, below which torch's native kernels are faster (batch 1: 4.3 against
5.4 ms). Training keeps torch's defaults (oneDNN), which win at training batch sizes.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

#: Smallest batch at which oneDNN convolutions beat the native ones on CPU.
ONEDNN_FROM = 8


@contextmanager
def inference_kernels(batch_size: int, device: str | torch.device = "cpu") -> Iterator[None]:
    """Inside: NNPACK off, and oneDNN off for batches below ``ONEDNN_FROM`` (CPU only)."""
    if torch.device(device).type != "cpu":
        yield
        return
    onednn = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = batch_size >= ONEDNN_FROM
    try:
        with torch.backends.nnpack.flags(enabled=False):
            yield
    finally:
        torch.backends.mkldnn.enabled = onednn
