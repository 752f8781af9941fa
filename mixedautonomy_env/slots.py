"""Fixed CAV agent slots, filled first in, first out (the paper's n_RL, Flow's rl_veh queue)."""

from __future__ import annotations

import numpy as np


class SlotTable:
    """``n`` slots. A CAV keeps its slot until it leaves the network; a freed slot goes to the
    earliest-departed CAV that has none (lowest free slot first). CAVs beyond ``n`` drive as humans.
    """

    def __init__(self, n: int) -> None:
        self.slots: list[str | None] = [None] * n
        self._where: dict[str, int] = {}

    def reset(self) -> None:
        self.slots = [None] * len(self.slots)
        self._where = {}

    def update(self, cavs_in_order: tuple[str, ...]) -> list[str | None]:
        """Take the CAVs now in the network (departure order); return slot -> vehicle id or None."""
        present = set(cavs_in_order)
        for vid in [v for v in self._where if v not in present]:
            self.slots[self._where.pop(vid)] = None
        free = [i for i, v in enumerate(self.slots) if v is None]
        if free:
            waiting = (v for v in cavs_in_order if v not in self._where)
            for i, vid in zip(free, waiting):
                self.slots[i] = vid
                self._where[vid] = i
        return self.slots

    @staticmethod
    def rows(slots: list[str | None], cav_ids: tuple[str, ...]) -> np.ndarray:
        """Each slot's row in ``cav_ids`` (the snapshot's CAV arrays), -1 for an empty slot."""
        index = {vid: i for i, vid in enumerate(cav_ids)}
        return np.array([-1 if v is None else index[v] for v in slots], dtype=np.int64)
