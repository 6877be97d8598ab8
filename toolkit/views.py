"""Source-view selection by the PatchmatchNet / MVSNet `colmap_input` pair score.

score(i, j) = Σ over sparse points seen by both i and j of exp(−(θ − θ0)² / (2σ²)),
where θ is the angle (degrees) at the point between the rays to the two camera centres, θ0 = 5°,
σ = 1 for θ ≤ θ0 and σ = 10 otherwise. A view's sources are the `num` others with the highest
scores (ties broken by the lower index, pairs scoring 0 never chosen).
"""
from __future__ import annotations

import itertools

import numpy as np

THETA0_DEG = 5.0
SIGMA_LOW = 1.0
SIGMA_HIGH = 10.0


def pair_scores(centres: np.ndarray, points: np.ndarray, tracks: list[np.ndarray]) -> np.ndarray:
    """(V, V) symmetric score matrix. centres (V, 3) camera centres, points (P, 3), tracks[p]
    the view indices observing point p."""
    centres = np.asarray(centres, np.float64)
    v = len(centres)
    scores = np.zeros((v, v), np.float64)
    by_len: dict[int, list[int]] = {}
    for p, tr in enumerate(tracks):
        if len(tr) >= 2:
            by_len.setdefault(len(tr), []).append(p)
    for length, pids in by_len.items():
        tr = np.stack([np.asarray(tracks[p]) for p in pids])          # (P, L)
        pts = np.asarray(points)[pids]                                 # (P, 3)
        rays = centres[tr] - pts[:, None]                              # (P, L, 3)
        rays /= np.linalg.norm(rays, axis=2, keepdims=True)
        comb = np.array(list(itertools.combinations(range(length), 2)))
        a, b = comb[:, 0], comb[:, 1]
        cos = np.clip((rays[:, a] * rays[:, b]).sum(2), -1, 1)         # (P, C)
        theta = np.degrees(np.arccos(cos))
        sigma = np.where(theta <= THETA0_DEG, SIGMA_LOW, SIGMA_HIGH)
        s = np.exp(-((theta - THETA0_DEG) ** 2) / (2 * sigma ** 2))
        np.add.at(scores, (tr[:, a].ravel(), tr[:, b].ravel()), s.ravel())
    return scores + scores.T


def top_sources(scores: np.ndarray, view: int, num: int = 10) -> list[int]:
    """The `num` best-scoring other views for `view` (fewer if fewer share points)."""
    row = scores[view].copy()
    row[view] = -np.inf
    order = np.lexsort((np.arange(len(row)), -row))
    return [int(j) for j in order if row[j] > 0][:num]
