"""Agent-local frames (docs/design.md §3): origin at the target's position at t0, x along its heading.

``to_local`` and ``to_global`` are exact inverses, so predictions map back to the map frame.
"""

from __future__ import annotations

import numpy as np


def to_local(xy: np.ndarray, origin: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Map-frame points (..., 2) into frames with ``origin`` (B, 2) and heading ``psi`` (B,).

    ``xy`` has the batch axis first: (B, ..., 2).
    """
    extra = (1,) * (xy.ndim - 2)
    c = np.cos(psi).reshape(-1, *extra)
    s = np.sin(psi).reshape(-1, *extra)
    d = xy - origin.reshape(-1, *extra, 2)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_global(xy: np.ndarray, origin: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """The inverse of :func:`to_local`."""
    extra = (1,) * (xy.ndim - 2)
    c = np.cos(psi).reshape(-1, *extra)
    s = np.sin(psi).reshape(-1, *extra)
    gx = c * xy[..., 0] - s * xy[..., 1]
    gy = s * xy[..., 0] + c * xy[..., 1]
    return np.stack([gx, gy], axis=-1) + origin.reshape(-1, *extra, 2)


def rotate(v: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Vectors (B, ..., 2) rotated by -psi (map-frame directions into local frames)."""
    return to_local(v, np.zeros((len(psi), 2)), psi)


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi
