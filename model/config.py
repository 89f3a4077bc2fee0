"""Every size and training setting of the models, in one typed place (defaults: the paper's)."""

from __future__ import annotations

import math
from dataclasses import dataclass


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
    modes: int = 3  # m
    future: int = 30
    max_accel: float = 8.0  # m/s^2, bound of predicted accelerations
    max_steer: float = math.pi / 4
    use_map: bool = True  # ablations: False masks the polylines out
    use_neighbours: bool = True  # False masks the other agents out
    joint_mask: bool = True  # joint-StarNet: False is the no-mask ablation
    #: Not in the paper (off by default): the decoder also sees the target's current speed and
    #: length, the two numbers the kinematic layer integrates its actions from, instead of
    #: having to recover them from the track embedding.
    decoder_state: bool = False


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
    schedule: str = "plateau"
    beta: float = 1.0  # weight of the mode classification loss
    seed: int = 0
    time_budget_min: float = 0.0  # wall-clock minutes; 0: no limit
    #: CPU minutes of this process (all its threads); 0: no limit. Unlike wall time it does not
    #: shrink when other work shares the machine, so budgets compare across runs.
    cpu_budget_min: float = 0.0
    max_val_samples: int = 0  # 0: the whole validation split each epoch


#: Named sizes for ``starnet fit --size``: the paper's, and a faster CPU configuration
#: (half-width track encoders, embeddings and decoder, one GRU layer; see benchmarks/README.md
#: for speeds: the track encoders over every neighbour are most of a training step).
SIZES = {
    "paper": ModelConfig(),
    "fast": ModelConfig(d_track=64, d_action=32, track_widths=(16, 32, 64), decoder_widths=(256, 128),
                        gru_hidden=256, gru_layers=1),
}
