"""Eq. 2: accumulate aligned frame labels as per-point votes.

The sparse (point, label) -> count table is a vectorised open-addressing hash table
(Fibonacci hashing, linear probing), so a frame costs O(visible points) whatever the
number of labels a point has met; with real masks a point can meet dozens of ids.
Counts only grow, so the most-voted label of a point can only change to the label it
just received: keeping ``best_label`` / ``best_count`` per point makes S_final exact
without ever scanning a point's other labels.
"""

from __future__ import annotations

import numpy as np

_EMPTY = np.uint64(0xFFFFFFFFFFFFFFFF)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


class HashCounter:
    """Counts per uint64 key, batch-incremented; keys within one batch must be unique."""

    def __init__(self, capacity_bits: int = 16) -> None:
        self._alloc(capacity_bits)
        self.size = 0

    def _alloc(self, bits: int) -> None:
        self.bits = bits
        self.keys = np.full(1 << bits, _EMPTY, dtype=np.uint64)
        self.counts = np.zeros(1 << bits, dtype=np.int32)

    def _slots(self, keys: np.ndarray) -> np.ndarray:
        """Slot of each key, inserting missing keys (count 0)."""
        mask = np.uint64((1 << self.bits) - 1)
        with np.errstate(over="ignore"):
            h = (keys * _GOLDEN) >> np.uint64(64 - self.bits)
        out = np.empty(keys.size, dtype=np.int64)
        todo = np.arange(keys.size)
        while todo.size:
            s = h[todo].astype(np.int64)
            cur = self.keys[s]
            found = cur == keys[todo]
            out[todo[found]] = s[found]
            empty = cur == _EMPTY
            if empty.any():
                # Several keys may race for one empty slot: the last write wins, the
                # others see a foreign key on read-back and probe on.
                self.keys[s[empty]] = keys[todo[empty]]
                won = np.zeros(todo.size, dtype=bool)
                won[empty] = self.keys[s[empty]] == keys[todo[empty]]
                out[todo[won]] = s[won]
                self.size += int(won.sum())
                found |= won
            todo = todo[~found]
            h[todo] = (h[todo] + np.uint64(1)) & mask
        return out

    def increment(self, keys: np.ndarray) -> np.ndarray:
        """Add 1 to each key's count (keys unique); returns the new counts."""
        if (self.size + keys.size) * 2 > (1 << self.bits):
            self._grow(self.size + keys.size)
        slots = self._slots(keys)
        self.counts[slots] += 1
        return self.counts[slots]

    def _grow(self, need: int) -> None:
        live = self.keys != _EMPTY
        old_keys, old_counts = self.keys[live], self.counts[live]
        bits = self.bits
        while (1 << bits) < 4 * need:
            bits += 1
        self._alloc(bits)
        self.size = 0
        slots = self._slots(old_keys)
        self.counts[slots] = old_counts


class VoteTable:
    """Per-point label votes; ``labels`` is the running S_final (most voted label).

    Ties go to the label voted for last: a point that an earlier, under-segmented mask
    gave a neighbour's label moves to its own label as soon as that label catches up,
    after which Alg. 1 finds it there.
    """

    def __init__(self, n_points: int) -> None:
        self.table = HashCounter()
        self.labels = np.zeros(n_points, dtype=np.int32)
        self.best = np.zeros(n_points, dtype=np.int32)

    @property
    def n_entries(self) -> int:
        """Distinct (point, label) pairs seen."""
        return self.table.size

    def add(self, index: np.ndarray, label: np.ndarray) -> None:
        """Add one vote ``label[i]`` for point ``index[i]``; ``index`` holds no repeats.

        Label 0 (background) casts no vote.
        """
        keep = label > 0
        index = index[keep]
        label = label[keep]
        if index.size == 0:
            return
        keys = (index.astype(np.uint64) << np.uint64(32)) | label.astype(np.uint64)
        counts = self.table.increment(keys)
        better = counts >= self.best[index]
        self.best[index[better]] = counts[better]
        self.labels[index[better]] = label[better]
