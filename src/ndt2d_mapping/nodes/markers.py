"""Which RViz marker ids the ``data_handle`` node sent for which cell (no rospy)."""
from __future__ import annotations

from typing import Dict, List, Tuple

import numpy as np


class MarkerBook:
    """Which marker ids were sent for which cell slot: a whole cell is marker 4·slot, its
    quarter q 4·slot + q; a cell that became mixed (or whole) must delete the ids it no
    longer uses."""

    def __init__(self):
        self._sent: Dict[int, set] = {}

    def ids(self, slots: np.ndarray, cells, reset: bool = False) -> Tuple[np.ndarray, List[int]]:
        """(the marker id of each row of ``cells``, the ids sent before for ``slots`` that
        they no longer use, to delete).  ``cells``: the drawn ones among the changed
        ``slots``; ``reset``: every marker was deleted."""
        if reset:
            self._sent.clear()
        ids = 4 * np.asarray(cells.slots, dtype=np.int64) + np.maximum(cells.part, 0)
        now: Dict[int, set] = {}
        for slot, marker in zip(np.asarray(cells.slots).tolist(), ids.tolist()):
            now.setdefault(slot, set()).add(marker)
        stale: List[int] = []
        for slot in np.asarray(slots).tolist():
            sent = now.get(slot)
            stale.extend(sorted(self._sent.pop(slot, set()) - (sent or set())))
            if sent:
                self._sent[slot] = sent
        return ids, stale
