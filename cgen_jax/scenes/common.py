"""What the scenes share: matching the objects of one scene to another's."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def match_objects(before: np.ndarray, after: np.ndarray, radius_m: float
                  ) -> tuple[list[tuple[int, int]], np.ndarray, np.ndarray]:
    """Match cube positions ``before [K, 2]`` to ``after [L, 2]`` (Hungarian, on distance).

    Pairs farther apart than ``radius_m`` are not a match (the cube was removed there and
    another added elsewhere). Returns ``(pairs, removed [K] bool, added [L] bool)``.
    """
    before, after = np.reshape(before, (-1, 2)), np.reshape(after, (-1, 2))
    pairs = []
    if len(before) and len(after):
        cost = np.linalg.norm(before[:, None] - after[None], axis=-1)
        # Pairs out of reach cost more than any in reach, so that a far pair never takes a
        # cube that had a match within the radius.
        rows, cols = linear_sum_assignment(np.where(cost <= radius_m, cost, 1e6))
        pairs = [(int(i), int(j)) for i, j in zip(rows, cols) if cost[i, j] <= radius_m]
    removed = np.ones(len(before), bool)
    added = np.ones(len(after), bool)
    for i, j in pairs:
        removed[i], added[j] = False, False
    return pairs, removed, added
