"""Lanelet centrelines computed the way lanelet2 computes ``lanelet.centerline``.

Why copy lanelet2's rule instead of averaging both bounds by arc length: the samples and the
model read centrelines as "road property" polylines, and users compare them with lanelet2's.
Averaging by arc length drifts up to 2 m from lanelet2 where one bound has far more vertices
than the other; this zipper walk stays within centimetres.

The walk: centre points are midpoints of rungs between a vertex of the left and one of the
right bound. From the current rung, the next vertex on either bound (any later vertex, nearest
to the other bound's current vertex first) is a candidate if the new centre segment crosses
no bound and the new rung crosses neither bound; the shorter of the best left and best right
rung wins.
"""

from __future__ import annotations

import numpy as np


def _orient(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    return (b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (p[..., 0] - a[..., 0])


def _on_segment(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    return (
        (np.minimum(a[..., 0], b[..., 0]) <= p[..., 0]) & (p[..., 0] <= np.maximum(a[..., 0], b[..., 0]))
        & (np.minimum(a[..., 1], b[..., 1]) <= p[..., 1]) & (p[..., 1] <= np.maximum(a[..., 1], b[..., 1]))
    )


def segments_intersect(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether segment p-q meets each segment a[k]-b[k] (touching counts)."""
    o1, o2 = _orient(a, b, p), _orient(a, b, q)
    o3, o4 = _orient(p, q, a), _orient(p, q, b)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    touch = (
        ((o1 == 0) & _on_segment(a, b, p)) | ((o2 == 0) & _on_segment(a, b, q))
        | ((o3 == 0) & _on_segment(p, q, a)) | ((o4 == 0) & _on_segment(p, q, b))
    )
    return proper | touch


class _Bounds:
    def __init__(self, left: np.ndarray, right: np.ndarray) -> None:
        self.seg = {True: (left[:-1], left[1:]), False: (right[:-1], right[1:])}
        self.entry = (right[0], left[0])
        self.exit = (left[-1], right[-1])

    def _hits(self, is_left: bool, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        a, b = self.seg[is_left]
        return segments_intersect(p, q, a, b)

    def _crosses(self, line: tuple[np.ndarray, np.ndarray], p: np.ndarray, q: np.ndarray) -> bool:
        a, b = line
        if not segments_intersect(p, q, a[None], b[None])[0]:
            return False
        return bool(_orient(a, b, q) > 0)

    def centre_segment_blocked(self, p: np.ndarray, q: np.ndarray) -> bool:
        for side in (True, False):
            a, _ = self.seg[side]
            hit = self._hits(side, p, q) & ~np.all(a == p, axis=1)
            if hit.any():
                return True
        return self._crosses(self.entry, p, q) or self._crosses(self.exit, p, q)

    def rung_crosses(self, is_left: bool, p: np.ndarray, q: np.ndarray) -> bool:
        """Segment p->q meets a segment of one bound that does not touch q."""
        a, b = self.seg[is_left]
        hit = self._hits(is_left, p, q) & ~np.all(a == q, axis=1) & ~np.all(b == q, axis=1)
        return bool(hit.any())


def _closest_candidate(
    bound: np.ndarray, first: int, other: np.ndarray, bounds: _Bounds, last: np.ndarray, is_left: bool
) -> tuple[int, float | None]:
    best_i, best_d = -1, None
    d_last_other = float(np.linalg.norm(other - last))
    dist = np.linalg.norm(bound - other, axis=1)
    for k in np.argsort(dist, kind="stable"):
        if k < first:
            continue
        half = dist[k] / 2
        if best_d is not None and half - d_last_other > best_d:
            break
        if best_d is not None and best_d <= half:
            continue
        cand = bound[k]
        centre = 0.5 * (other + cand)
        if (
            not bounds.centre_segment_blocked(last, centre)
            and not bounds.rung_crosses(is_left, other, cand)
            and not bounds.rung_crosses(not is_left, cand, other)
        ):
            best_i, best_d = int(k), float(half)
    return best_i, best_d


def lanelet_centerline(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The (n, 2) centreline of a lanelet whose bounds both run in driving direction."""
    bounds = _Bounds(left, right)
    pts = [0.5 * (left[0] + right[0])]
    i = j = 0
    if np.array_equal(left[0], right[0]):
        i = 1
    while True:
        li, ld = _closest_candidate(left, i + 1, right[j], bounds, pts[-1], True)
        rj, rd = _closest_candidate(right, j + 1, left[min(i, len(left) - 1)], bounds, pts[-1], False)
        if ld is not None and (rd is None or ld <= rd):
            i = li
        elif rd is not None:
            j = rj
        else:
            break
        pts.append(0.5 * (left[i] + right[j]))
    if not (i == len(left) - 1 and j == len(right) - 1):
        pts.append(0.5 * (left[-1] + right[-1]))
    return np.array(pts)
