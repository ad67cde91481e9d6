"""Eq. 2: accumulate aligned frame labels as per-point votes.

A sparse (point, label) -> count table kept as a few label/count slots per point. The
slot arrays grow by one column whenever a point meets more distinct labels than there
are slots, so the table is exact, and most points need only one or two slots.
"""

from __future__ import annotations

import numpy as np


class VoteTable:
    """Per-point label votes; ``labels`` is the running S_final (most voted label).

    Ties go to the label first seen at that point (slots fill in order of first
    appearance and ``argmax`` takes the first maximum): deterministic, order-aware.
    """

    def __init__(self, n_points: int, slots: int = 2) -> None:
        self.slot_label = np.zeros((n_points, slots), dtype=np.int32)
        self.slot_count = np.zeros((n_points, slots), dtype=np.int32)
        self.labels = np.zeros(n_points, dtype=np.int32)

    @property
    def n_slots(self) -> int:
        return int(self.slot_label.shape[1])

    def add(self, index: np.ndarray, label: np.ndarray) -> None:
        """Add one vote ``label[i]`` for point ``index[i]``; ``index`` holds no repeats.

        Label 0 (background) casts no vote.
        """
        keep = label > 0
        index = index[keep]
        label = label[keep]
        if index.size == 0:
            return
        sl = self.slot_label[index]
        sc = self.slot_count[index]
        hit = sl == label[:, None]
        found = hit.any(axis=1)
        slot = np.where(found, hit.argmax(axis=1), -1)
        empty = sc == 0
        need = ~found
        has_empty = empty.any(axis=1)
        if (need & ~has_empty).any():
            # Some point met one more distinct label than it has slots: grow the table.
            self.slot_label = np.pad(self.slot_label, ((0, 0), (0, 1)))
            self.slot_count = np.pad(self.slot_count, ((0, 0), (0, 1)))
            sl = self.slot_label[index]
            sc = self.slot_count[index]
            empty = sc == 0
            has_empty = empty.any(axis=1)
        slot = np.where(need, empty.argmax(axis=1), slot)
        self.slot_label[index, slot] = label
        self.slot_count[index, slot] += 1
        sc = self.slot_count[index]
        best = sc.argmax(axis=1)  # first maximum: the oldest slot wins ties
        self.labels[index] = self.slot_label[index, best]
