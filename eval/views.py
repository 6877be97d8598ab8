"""Source-view orderings and the view sets a sample is evaluated with.

A sample has views 0..n-1, one of them the keyview. An ordering lists the source views (all but
the keyview); the view sets are its prefixes of length 1..N. As in the reference, a view set
is handed to the model in the sample's own order: sorted([keyview] + sources), with the keyview
index recomputed.

- nearest: sources by |index - keyview index| (ties: lower index first, a stable sort).
- quasi-optimal: the model runs on every (keyview, one source) pair; sources by that pair's
  absrel, ascending (ties and failed pairs, scored +inf, keep the nearest order's precedence).
"""
from __future__ import annotations

import math

ORDERINGS = ("quasi-optimal", "nearest")


def source_views(num_views: int, keyview_idx: int) -> list[int]:
    return [i for i in range(num_views) if i != keyview_idx]


def nearest_order(num_views: int, keyview_idx: int) -> list[int]:
    return sorted(source_views(num_views, keyview_idx), key=lambda i: abs(i - keyview_idx))


def quasi_optimal_order(pair_scores: dict[int, float], num_views: int, keyview_idx: int) -> list[int]:
    """Order sources by their pair absrel; NaN (failed) pairs go last."""
    def score(i: int) -> float:
        s = pair_scores.get(i, math.inf)
        return math.inf if s is None or not math.isfinite(s) else s
    return sorted(nearest_order(num_views, keyview_idx), key=score)


def view_set(keyview_idx: int, sources: list[int]) -> tuple[list[int], int]:
    """(view indices in sample order, keyview index within them)."""
    views = sorted([keyview_idx, *sources])
    return views, views.index(keyview_idx)


def growing_sets(order: list[int], max_source_views: int | None) -> list[list[int]]:
    n = len(order) if max_source_views is None else min(len(order), max_source_views)
    return [order[:k] for k in range(1, n + 1)]
