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

    ``v0`` and ``lr`` broadcast against ``actions[..., 0, 0]``. Explicit Euler makes every state
    a prefix sum of the previous ones' increments (speed of the accelerations, yaw of the yaw
    rates, position of the velocities), so the rollout is three cumulative sums instead of a
    30-step Python loop: about 10 operations forward and backward instead of 300.
    """
    a, steer = actions[..., 0], actions[..., 1]
    beta = torch.atan(0.5 * torch.tan(steer))  # lr / (lf + lr) = 1/2
    # The state *before* step t: exclusive prefix sums.
    v = v0[..., None] + dt * (torch.cumsum(a, dim=-1) - a)
    yaw_rate = v / lr[..., None] * torch.sin(beta) * dt
    psi = torch.cumsum(yaw_rate, dim=-1) - yaw_rate
    heading = psi + beta
    vel = torch.stack([v * torch.cos(heading), v * torch.sin(heading)], dim=-1) * dt
    return torch.cumsum(vel, dim=-2)


def states(v0: torch.Tensor, actions: torch.Tensor, lr: torch.Tensor, dt: float = DT
           ) -> tuple[torch.Tensor, torch.Tensor]:
    """Speed (..., T) and body heading (..., T) after each of the T actions, by the same Euler
    steps as :func:`rollout` (heading in the local frame, radians)."""
    a, steer = actions[..., 0], actions[..., 1]
    beta = torch.atan(0.5 * torch.tan(steer))
    v_before = v0[..., None] + dt * (torch.cumsum(a, dim=-1) - a)
    yaw_rate = v_before / lr[..., None] * torch.sin(beta) * dt
    return v_before + dt * a, torch.cumsum(yaw_rate, dim=-1)
