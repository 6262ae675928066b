"""zorder — parallel BVHs (and, to come, octrees and k-d trees) after Karras 2012,
"Maximizing Parallelism in the Construction of BVHs, Octrees, and k-d Trees".

    >>> import zorder
    >>> bvh = zorder.BVH.from_triangles(vertices, faces)
    >>> bvh.timings   # milliseconds per stage, as in the paper's Table 1
"""
from __future__ import annotations

from . import _core
from .bvh import BVH

__version__ = "0.1.0"
__all__ = ["BVH", "max_threads", "__version__"]


def max_threads() -> int:
    """Number of threads `threads=None` uses (OpenMP's default)."""
    return _core.max_threads()
