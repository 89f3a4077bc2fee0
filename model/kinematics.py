"""The differentiable bicycle-model rollout (torch), the model's output layer.

Same equations as the NumPy reference :mod:`pipeline.kinematics` (tested against it): explicit
Euler, dt = 0.1 s, lf = lr = length / 2, starting in the agent's local frame at (0, 0, 0, v0).
"""

from __future__ import annotations

import torch

from pipeline.config import DT


def bound_actions(raw: torch.Tensor, max_accel: float, max_steer: float) -> torch.Tensor:
    """Squash raw (..., 2) outputs into |acceleration| <= max_accel, |steering| <= max_steer."""
    return torch.stack([max_accel * torch.tanh(raw[..., 0]), max_steer * torch.tanh(raw[..., 1])], dim=-1)


def rollout(v0: torch.Tensor, actions: torch.Tensor, lr: torch.Tensor, dt: float = DT) -> torch.Tensor:
    """Positions (..., T, 2) after each of the T actions (..., T, 2) from (0, 0, 0, v0).

    ``v0`` and ``lr`` broadcast against ``actions[..., 0, 0]``.
    """
    x = torch.zeros_like(actions[..., 0, 0])
    y = torch.zeros_like(x)
    psi = torch.zeros_like(x)
    v = v0.expand_as(x)
    lr = lr.expand_as(x)
    out = []
    for t in range(actions.shape[-2]):
        a, steer = actions[..., t, 0], actions[..., t, 1]
        beta = torch.atan(0.5 * torch.tan(steer))  # lr / (lf + lr) = 1/2
        x = x + v * torch.cos(psi + beta) * dt
        y = y + v * torch.sin(psi + beta) * dt
        psi = psi + v / lr * torch.sin(beta) * dt
        v = v + a * dt
        out.append(torch.stack([x, y], dim=-1))
    return torch.stack(out, dim=-2)
