"""Small pieces shared by the tree facades."""
from __future__ import annotations

import numpy as np


def domain(core) -> tuple[np.ndarray, np.ndarray]:
    """(lower corner, upper corner) of a tree's Morton cube, in its dtype."""
    x, y, z, side = core.domain_lo_side
    dt = np.dtype(core.dtype)
    lo = np.array([x, y, z], dtype=dt)
    return lo, (lo + dt.type(side)).astype(dt)
