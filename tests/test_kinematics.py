"""The NumPy bicycle model: forward(inverse(track)) reproduces tracks; known closed forms."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline import kinematics
from pipeline.config import DT


def test_constant_steering_drives_a_circle() -> None:
    lr = 1.4
    steer = 0.2
    beta = np.arctan(0.5 * np.tan(steer))
    states = kinematics.rollout(0.0, 0.0, 0.0, 8.0, np.zeros(400), np.full(400, steer), lr)
    # Yaw rate v / lr * sin(beta); the Euler polygon's vertices lie on a circle around a fixed centre.
    np.testing.assert_allclose(np.diff(states[:, 2]), 8.0 / lr * np.sin(beta) * DT)
    xy = states[:, :2]
    (ax, ay), (bx, by), (cx, cy) = xy[0], xy[100], xy[200]
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    ux = ((ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by)) / d
    uy = ((ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax)) / d
    r = np.hypot(xy[:, 0] - ux, xy[:, 1] - uy)
    omega = 8.0 / lr * np.sin(beta) * DT
    np.testing.assert_allclose(r, 8.0 * DT / (2 * np.sin(omega / 2)), rtol=1e-9)


def test_acceleration_integrates_speed() -> None:
    states = kinematics.rollout(1.0, 2.0, 0.5, 0.0, np.full(30, 2.0), np.zeros(30), 2.0)
    np.testing.assert_allclose(states[:, 3], 2.0 * DT * np.arange(1, 31))
    np.testing.assert_allclose(states[:, 2], 0.5)  # no steering, no yaw


@settings(max_examples=60, deadline=None)
@given(
    v0=st.floats(0.0, 20.0), a=st.floats(-3.0, 3.0), steer=st.floats(-0.5, 0.5), psi0=st.floats(-3.1, 3.1),
    lr=st.floats(0.8, 3.0), seed=st.integers(0, 2**16),
)
def test_forward_of_inverse_reproduces_positions(v0, a, steer, psi0, lr, seed) -> None:
    rng = np.random.default_rng(seed)
    accel = a + rng.normal(0, 0.5, 24)
    steers = np.clip(steer + rng.normal(0, 0.05, 24), -0.7, 0.7)
    truth = kinematics.rollout(5.0, -3.0, psi0, v0, accel, steers, lr)
    xy = np.concatenate([[[5.0, -3.0]], truth[:, :2]])
    speed, steer_hat = kinematics.inverse(xy, psi0, lr)
    accel_hat = np.append(np.diff(speed) / DT, 0.0)
    again = kinematics.rollout(5.0, -3.0, psi0, speed[0], accel_hat, steer_hat, lr)
    assert np.abs(again[:, :2] - truth[:, :2]).max() < 0.01  # within a centimetre


def test_inverse_of_a_reversing_vehicle() -> None:
    truth = kinematics.rollout(0.0, 0.0, 0.3, -2.0, np.zeros(10), np.full(10, 0.1), 1.5)
    xy = np.concatenate([[[0.0, 0.0]], truth[:, :2]])
    speed, steer = kinematics.inverse(xy, 0.3, 1.5)
    np.testing.assert_allclose(speed, -2.0, atol=1e-9)
    np.testing.assert_allclose(steer, 0.1, atol=1e-9)


def test_batched_inverse_matches_single() -> None:
    rng = np.random.default_rng(1)
    xy = np.cumsum(rng.normal(0.5, 0.1, (3, 20, 2)), axis=1)
    psi0 = np.array([0.7, 0.8, 0.9])
    speed, steer = kinematics.inverse(xy, psi0, np.array([1.0, 1.5, 2.0]))
    for i, lr in enumerate([1.0, 1.5, 2.0]):
        s1, d1 = kinematics.inverse(xy[i], psi0[i], lr)
        np.testing.assert_allclose(speed[i], s1)
        np.testing.assert_allclose(steer[i], d1)
