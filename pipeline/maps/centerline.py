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
    """Both bounds' segments and the entry and exit rungs in one array, so a candidate's three
    segments (its centre segment and its rung, both ways) meet all of them in one vectorised test."""

    def __init__(self, left: np.ndarray, right: np.ndarray) -> None:
        entry, exit_ = (right[0], left[0]), (left[-1], right[-1])
        self.a = np.concatenate([left[:-1], right[:-1], [entry[0], exit_[0]]])  # (S, 2) segment starts
        self.b = np.concatenate([left[1:], right[1:], [entry[1], exit_[1]]])  # ... and ends
        n_left, n_right = len(left) - 1, len(right) - 1
        self.side = {True: slice(0, n_left), False: slice(n_left, n_left + n_right)}
        self.bounds = slice(0, n_left + n_right)
        self.rungs = slice(n_left + n_right, None)  # entry, exit

    def candidate_blocked(self, is_left: bool, last: np.ndarray, other: np.ndarray, cand: np.ndarray) -> bool:
        """Whether the rung from ``other`` (on the other bound) to ``cand`` (on bound ``is_left``)
        is no candidate: its centre segment from ``last`` crosses a bound (a segment not
        starting at ``last``) or leaves through the entry or the exit rung, or the rung crosses a
        segment of either bound that does not touch its far end."""
        centre = 0.5 * (other + cand)
        p = np.stack([last, other, cand])[:, None]  # (3, 1, 2): the centre segment, the rung both ways
        q = np.stack([centre, cand, other])[:, None]
        hit = segments_intersect(p, q, self.a, self.b)  # (3, S)
        rungs, mine, theirs = self.rungs, self.side[is_left], self.side[not is_left]
        if (hit[0, self.bounds] & ~np.all(self.a[self.bounds] == last, axis=1)).any():
            return True
        if (hit[0, rungs] & (_orient(self.a[rungs], self.b[rungs], centre) > 0)).any():
            return True
        return self._meets(hit[1, mine], mine, cand) or self._meets(hit[2, theirs], theirs, other)

    def _meets(self, hit: np.ndarray, side: slice, end: np.ndarray) -> bool:
        """Whether a rung meets a segment of one bound (``hit`` over its segments) that does not
        touch the rung's far ``end``."""
        return bool((hit & ~np.all(self.a[side] == end, axis=1) & ~np.all(self.b[side] == end, axis=1)).any())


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
        if not bounds.candidate_blocked(is_left, last, other, bound[k]):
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
