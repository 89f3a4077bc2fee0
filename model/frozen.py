"""The frozen stage of a warm-started joint model (issue 15; not in the paper).

A joint-StarNet ``--init`` from a trained StarNet starts with that StarNet's local steps (track
encoders, star graph, map-dependent MHA) and a fresh Joint MHA. For the first
``TrainConfig.frozen_epochs`` epochs only the Joint MHA and the decoder learn: every scene's local
features z^k_j and action embeddings w are computed once with the initial weights and kept in
memory, so a step costs the Joint MHA and the decoder alone (about a fifth of an end-to-end step
on the shared INTERACTION data, benchmarks/README.md). Then the whole model trains end to end.

The local steps are deterministic (no dropout, the only BatchNorm is in the decoder), so the
cached features are exactly what a full forward computes while they stay frozen; a run resumed
inside the stage computes them again from its checkpoint's (unchanged) local weights.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from model.data import Batch, JointStoreDataset, store_scale
from model.joint import JointStarNet
from pipeline.progress import progress_bar

#: Scenes per forward pass while the features are computed.
ENCODE_SCENES = 256


class FrozenJoint(nn.Module):
    """What the frozen stage trains: batches of :class:`FrozenScenes` through the model's Joint MHA
    and decoder (``JointStarNet.from_features``); the same outputs as the model's forward."""

    def __init__(self, model: JointStarNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.model.from_features(batch["z"], batch["w"], batch)


class FrozenScenes(Dataset):
    """The joint scenes of ``scenes`` with their local features computed once by ``model``.

    A batch holds what the Joint MHA, the decoder and the loss read: ``z`` (R, K', D) and ``w``
    (R, d_action) for the R candidate rows, ``scalars``, ``future``, and the scene structure
    (``scene``, ``cand``, ``context``, ``joint_k``) as :class:`model.data.JointStoreDataset`
    gives it. Memory: K^2 x D floats per scene (524 MiB for the shared INTERACTION train split).
    """

    def __init__(self, scenes: JointStoreDataset, model: JointStarNet, device: str | torch.device = "cpu",
                 show_progress: bool = True) -> None:
        self.scenes = scenes
        k = scenes.k.astype(np.int64)
        self.row_start = np.concatenate([[0], np.cumsum(k)])  # scene -> its first row
        row_k = np.repeat(k, k)  # each row's K: its z^k_j for j < K are kept
        self.feat_start = np.concatenate([[0], np.cumsum(row_k)])  # row -> its first feature
        self.z = torch.empty(int(self.feat_start[-1]), model.cfg.d_track)
        self.w = torch.empty(int(self.row_start[-1]), model.cfg.d_action)
        self._encode(model, device, show_progress)

    def _encode(self, model: JointStarNet, device: str | torch.device, show_progress: bool) -> None:
        was_training = model.training
        model.eval()
        n = len(self.scenes)
        with torch.inference_mode(), progress_bar(disable=not show_progress) as bar:
            task = bar.add_task("frozen stage: local features", total=n, rate="")
            for first in range(0, n, ENCODE_SCENES):
                ids = list(range(first, min(first + ENCODE_SCENES, n)))
                batch = {key: v.to(device) for key, v in self.scenes.__getitems__(ids).items()}
                z, w = model.encode(batch, batch["context"].clamp(min=0))
                rows = slice(self.row_start[ids[0]], self.row_start[ids[-1] + 1])
                keep = torch.arange(z.shape[1], device=z.device)[None, :] < batch["joint_k"][batch["scene"], None]
                self.z[self.feat_start[rows.start]:self.feat_start[rows.stop]] = z[keep].cpu()
                self.w[rows] = w.cpu()
                bar.update(task, advance=len(ids), rate=f"{len(batch['cand'])} rows")
        model.train(was_training)

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitems__(self, indices: list[int]) -> Batch:
        layout = self.scenes.scene_rows(indices)
        kb = layout.context.shape[1]
        global_row = self.row_start[np.asarray(indices, dtype=np.int64)][layout.scene] + layout.cand
        keep = np.arange(kb)[None, :] < layout.k[layout.scene][:, None]  # (R, K')
        z = torch.zeros(len(global_row), kb, self.z.shape[1])
        z[torch.from_numpy(keep)] = self.z[torch.from_numpy((self.feat_start[global_row][:, None]
                                                              + np.arange(kb)[None, :])[keep])]
        order = np.argsort(layout.rows, kind="stable")  # one sorted read of each memmap
        arrays = self.scenes.rows_ds.arrays
        future = np.empty((len(order), *arrays["future"].shape[1:]), dtype=np.float32)
        future[order] = arrays["future"][layout.rows[order]] * store_scale("future")
        scalars = np.empty((len(order), *arrays["scalars"].shape[1:]), dtype=arrays["scalars"].dtype)
        scalars[order] = arrays["scalars"][layout.rows[order]]
        return {"z": z, "w": self.w[torch.from_numpy(global_row)], "future": torch.from_numpy(future),
                "scalars": torch.from_numpy(scalars)} | layout.tensors()
