"""Which CPU convolution kernels inference runs on, chosen by batch size.

Measured on StarNet's track encoders (benchmarks/model_speed.py, 1 thread, --size fast): with
oneDNN off torch picks NNPACK for some of the 1D convolutions, and NNPACK is the slowest choice at
every batch size (batch 4: 7.4 ms per sample against 2.5 ms); oneDNN's per-call setup only pays
from about 8 samples on, below which torch's native kernels are faster (batch 1: 4.3 against
5.4 ms). Training keeps torch's defaults (oneDNN), which win at training batch sizes.

Small batches also run on one intra-op thread (benchmarks/inference_threads.py, the cpu recipe,
idle machine: batch 1 2.57 ms on one thread against 2.61 on two, batch 4 1.00 against 1.16;
from 8 samples on two threads win, 0.64 against 0.82). Each of the ~1,100 small operators of a
one-sample forward waits for the second thread, and when the other core is busy that wait is
a time slice: two threads at batch 1 then took 13.6-289 ms against 4.5-5.5 ms on one.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

#: Smallest batch at which oneDNN convolutions beat the native ones on CPU.
ONEDNN_FROM = 8

#: Batches smaller than this run on one intra-op thread.
ONE_THREAD_BELOW = 8


@contextmanager
def inference_kernels(batch_size: int, device: str | torch.device = "cpu") -> Iterator[None]:
    """Inside: NNPACK off, oneDNN off for batches below ``ONEDNN_FROM`` and one intra-op thread
    for batches below ``ONE_THREAD_BELOW`` (CPU only; the caller's settings come back after)."""
    if torch.device(device).type != "cpu":
        yield
        return
    onednn, threads = torch.backends.mkldnn.enabled, torch.get_num_threads()
    torch.backends.mkldnn.enabled = batch_size >= ONEDNN_FROM
    if batch_size < ONE_THREAD_BELOW:
        torch.set_num_threads(1)
    try:
        with torch.backends.nnpack.flags(enabled=False):
            yield
    finally:
        torch.backends.mkldnn.enabled = onednn
        torch.set_num_threads(threads)
