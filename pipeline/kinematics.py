"""The kinematic bicycle model in NumPy, forward and inverse (docs/design.md §8).

State (x, y, psi, v), actions (acceleration a, steering angle delta), explicit Euler with
dt = 0.1 s and lf = lr = length / 2:

    beta = atan(lr / (lf + lr) * tan(delta))
    x' = v cos(psi + beta),  y' = v sin(psi + beta),  psi' = v / lr * sin(beta),  v' = a

This module is the reference: the simulator drives vehicles with it, the sampler derives past
actions with its inverse, and the model's differentiable torch rollout is tested against it.
All functions broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import DT

#: Below this speed (m/s) a step's steering angle is set to 0 (it is unobservable).
STEER_MIN_SPEED = 0.01


def slip_angle(steer: np.ndarray, lr: np.ndarray, lf: np.ndarray) -> np.ndarray:
    return np.arctan(lr / (lf + lr) * np.tan(steer))


def step(x, y, psi, v, accel, steer, lr, lf=None, dt: float = DT):
    """One explicit-Euler step; returns the next (x, y, psi, v)."""
    lf = lr if lf is None else lf
    beta = slip_angle(steer, lr, lf)
    return (
        x + v * np.cos(psi + beta) * dt,
        y + v * np.sin(psi + beta) * dt,
        psi + v / lr * np.sin(beta) * dt,
        v + accel * dt,
    )


def rollout(x0, y0, psi0, v0, accel: np.ndarray, steer: np.ndarray, lr, lf=None, dt: float = DT) -> np.ndarray:
    """States after each of the T actions along the last axis: (..., T, 4) of (x, y, psi, v)."""
    state = (np.asarray(x0, float), np.asarray(y0, float), np.asarray(psi0, float), np.asarray(v0, float))
    out = []
    for t in range(accel.shape[-1]):
        state = step(*state, accel[..., t], steer[..., t], lr, lf, dt)
        out.append(np.stack(state, axis=-1))
    return np.stack(out, axis=-2)


def inverse(xy: np.ndarray, psi0, lr, lf=None, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Speeds and steering angles that make the model reproduce a position track exactly.

    ``xy`` is (..., T, 2); returns (speed, steer), each (..., T-1), one per transition. Driving
    :func:`rollout` from (x0, y0, psi0, speed[0]) with ``accel = diff(speed) / dt`` (any last
    value) and ``steer`` passes through every position: a transition's speed is its
    displacement over dt (negative when the vehicle moves backwards relative to its heading),
    its slip angle the direction of the displacement relative to the heading, which the model's
    yaw update then carries forward. Steering is 0 where |speed| < STEER_MIN_SPEED.
    """
    lf = lr if lf is None else lf
    d = np.diff(np.asarray(xy, dtype=np.float64), axis=-2)
    dist = np.hypot(d[..., 0], d[..., 1]) / dt
    theta = np.arctan2(d[..., 1], d[..., 0])
    psi = np.asarray(psi0, dtype=np.float64) * np.ones(d.shape[:-2])
    lr_, lf_ = np.asarray(lr, dtype=np.float64), np.asarray(lf, dtype=np.float64)
    speeds, steers = [], []
    for t in range(d.shape[-2]):
        beta = (theta[..., t] - psi + np.pi) % (2 * np.pi) - np.pi
        backwards = np.abs(beta) > np.pi / 2
        v = np.where(backwards, -dist[..., t], dist[..., t])
        beta = np.where(backwards, (beta + 2 * np.pi) % (2 * np.pi) - np.pi, beta)
        beta = np.where(np.abs(v) < STEER_MIN_SPEED, 0.0, beta)
        steers.append(np.arctan(np.tan(beta) * (lf_ + lr_) / lr_))
        speeds.append(v)
        psi = psi + v / lr_ * np.sin(beta) * dt
    return np.stack(speeds, axis=-1), np.stack(steers, axis=-1)
