"""Private raster kernels of the renderer (:mod:`cflab.sim.render`): anti-aliasing ramps and
distances to resampled polylines."""

from __future__ import annotations

import logging

import cv2
import numpy as np
from scipy.spatial import cKDTree

_RESAMPLE_PX = 1.5  # target spacing (camera px) of the resampled centreline used for queries

logger = logging.getLogger("cflab.sim.render")


def _ramp(signed_distance_m: np.ndarray, inv_width_per_m: np.ndarray) -> np.ndarray:
    """Box-filter coverage of a pixel by a shape from the signed distance of its centre."""
    half = np.asarray(0.5, dtype=inv_width_per_m.dtype)
    out = half - signed_distance_m * inv_width_per_m
    return np.clip(out, 0, 1, out=out)


def _clean_polyline(pts: np.ndarray) -> np.ndarray:
    """Drop consecutive duplicate vertices (zero-length segments)."""
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-12
    return pts[keep]


def _resample_polyline(pts: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Subdivide every segment to at most ``spacing_m``; keeps all vertices (same polyline).

    Returns the dense vertices ``(m, 2)`` and their arc lengths ``(m,)`` in metres.
    """
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    k = np.maximum(1, np.ceil(seg_len / spacing_m)).astype(np.int64)
    idx = np.repeat(np.arange(len(seg)), k)
    start = np.repeat(np.cumsum(k) - k, k)
    frac = (np.arange(int(k.sum())) - start) / np.repeat(k, k)
    dense = np.vstack([pts[idx] + frac[:, None] * seg[idx], pts[-1:]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    return dense, s


def _polyline_distance(
    q: np.ndarray, dense: np.ndarray, s: np.ndarray, k_hint: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance from points ``q`` to a dense polyline, and arc length of the foot point.

    ``k_hint`` is an (approximately) nearest vertex index per point; if None it is found with a
    KD-tree. The exact foot point is then searched on the segments around the hint.
    """
    n_seg = len(dense) - 1
    if k_hint is None:
        _, k_hint = cKDTree(dense).query(q)
    # Walk the hint downhill to the locally nearest vertex (hints from pixel-rounded seeds can be
    # a few vertices off where vertices are denser than pixels).
    k = np.asarray(k_hint, dtype=np.int64).copy()
    active = np.arange(len(q))
    for _ in range(len(dense)):
        ka = k[active]
        qa = q[active]
        cand = np.clip(ka[:, None] + np.arange(-1, 2)[None, :], 0, n_seg)
        dv = dense[cand] - qa[:, None, :]
        step = np.argmin(np.einsum("nij,nij->ni", dv, dv), axis=1) - 1
        new_k = np.clip(ka + step, 0, n_seg)
        moved = new_k != ka
        k[active] = new_k
        active = active[moved]
        if active.size == 0:
            break
    offsets = np.arange(-2, 2)
    j = np.clip(k[:, None] + offsets[None, :], 0, n_seg - 1)  # (N, 4) candidate segments
    seg = np.diff(dense, axis=0)
    l2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-30)[j]
    ax, ay = dense[j, 0], dense[j, 1]
    bx, by = seg[j, 0], seg[j, 1]
    px = q[:, :1] - ax
    py = q[:, 1:] - ay
    t = np.clip((px * bx + py * by) / l2, 0.0, 1.0)
    dx = px - t * bx
    dy = py - t * by
    d2 = dx * dx + dy * dy
    best = np.argmin(d2, axis=1)
    rows = np.arange(len(q))
    best_d2 = d2[rows, best]
    jb = j[rows, best]
    best_s = s[jb] + t[rows, best] * np.sqrt(l2[rows, best])
    return np.sqrt(best_d2), best_s


def _dt_labels_row_major() -> bool:
    """Check that ``cv2.distanceTransformWithLabels`` numbers zero pixels in row-major order.

    The fast shaft path relies on it; otherwise a KD-tree is used (same result, slower).
    """
    src = np.full((9, 11), 255, dtype=np.uint8)
    zeros = [(1, 8), (4, 2), (7, 9)]  # (row, col), row-major order
    for r, c in zeros:
        src[r, c] = 0
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    ok = [int(labels[r, c]) for r, c in zeros] == [1, 2, 3] and int(labels[0, 10]) == 1 \
        and int(labels[8, 0]) == 2
    if not ok:
        logger.info("distanceTransformWithLabels label order differs; using the KD-tree path")
    return ok

