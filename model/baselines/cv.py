"""Constant velocity from the dataset's velocity at t0: the sanity anchor of every table."""

from __future__ import annotations

import numpy as np

from pipeline.config import DT


def predict(v_local: np.ndarray, future: int) -> np.ndarray:
    """(S, 1, F, 2) positions for local velocities (S, 2)."""
    t = np.arange(1, future + 1) * DT
    return (v_local[:, None, :] * t[None, :, None])[:, None]
