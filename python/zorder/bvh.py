"""The BVH facade: a binary radix tree over Morton-sorted primitives (Karras 2012)."""
from __future__ import annotations

import numpy as np

from . import _common, _core, _validate


class BVH:
    """A bounding volume hierarchy built in parallel by zorder.

    Build it with :meth:`from_boxes`, :meth:`from_triangles` or :meth:`from_points`.

    Node numbering (docs/layout.md): internal nodes ``0..n-2`` in the paper's
    Figure 3 layout (root 0; an internal node's index equals one end of its key
    range), leaves ``n-1..2n-2``; leaf ``n-1+i`` holds the i-th primitive in
    Morton order and ``order[i]`` is its input index. With n = 1 the single
    leaf is node 0 and ``children`` is empty.

    Arrays (read-only numpy views owned by the tree, no copy on access):

    - ``children`` (n-1, 2) int32: left and right child node numbers;
    - ``parent`` (2n-1,) int32: parent node, -1 for the root;
    - ``lower``, ``upper`` (2n-1, 3), input dtype: every node's box (leaves:
      the primitive's box; internal nodes: exactly the union of the children);
    - ``order`` (n,) int32; ``morton`` (n,) sorted codes, uint32 (30-bit) or
      uint64 (63-bit);
    - ``domain``: (lower corner, upper corner) of the Morton cube;
    - ``timings``: milliseconds for ``bounds``, ``morton``, ``sort``, ``build``,
      ``boxes``, ``total`` (the paper's Table 1 breakdown).
    """

    __slots__ = ("_core",)

    def __init__(self, core: _core.BVHCore):
        if not isinstance(core, _core.BVHCore):
            raise TypeError("BVH: build one with BVH.from_boxes, BVH.from_triangles or BVH.from_points")
        self._core = core

    # -- builders --------------------------------------------------------
    @classmethod
    def from_boxes(cls, lower, upper, *, morton_bits: int = 63, threads: int | None = None) -> "BVH":
        """BVH over n axis-aligned boxes given by (n, 3) lower and upper corners."""
        lower = _validate.coords("lower", lower)
        upper = _validate.coords("upper", upper, dtype=lower.dtype)
        if upper.shape != lower.shape:
            raise ValueError(f"upper: shape {upper.shape} differs from lower's {lower.shape}")
        return cls(_core.build_boxes(lower, upper, _validate.morton_bits(morton_bits), _validate.threads(threads)))

    @classmethod
    def from_triangles(cls, vertices, faces, *, morton_bits: int = 63, threads: int | None = None) -> "BVH":
        """BVH over a triangle mesh: vertices (V, 3) float, faces (F, 3) integer indices."""
        vertices = _validate.coords("vertices", vertices)
        faces = _validate.faces("faces", faces, vertices.shape[0])
        return cls(
            _core.build_triangles(vertices, faces, _validate.morton_bits(morton_bits), _validate.threads(threads))
        )

    @classmethod
    def from_points(cls, points, *, morton_bits: int = 63, threads: int | None = None) -> "BVH":
        """BVH over n points (n, 3); each leaf box is the point itself."""
        points = _validate.coords("points", points)
        return cls(_core.build_points(points, _validate.morton_bits(morton_bits), _validate.threads(threads)))

    # -- arrays ----------------------------------------------------------
    @property
    def children(self) -> np.ndarray:
        return self._core.children

    @property
    def parent(self) -> np.ndarray:
        return self._core.parent

    @property
    def lower(self) -> np.ndarray:
        return self._core.lower

    @property
    def upper(self) -> np.ndarray:
        return self._core.upper

    @property
    def order(self) -> np.ndarray:
        return self._core.order

    @property
    def morton(self) -> np.ndarray:
        return self._core.morton

    @property
    def domain(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower corner, upper corner) of the Morton cube, in the input dtype."""
        return _common.domain(self._core)

    @property
    def timings(self) -> dict[str, float]:
        return self._core.timings

    @property
    def kind(self) -> str:
        """'boxes', 'triangles' or 'points'."""
        return self._core.kind

    @property
    def morton_bits(self) -> int:
        return self._core.morton_bits

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self._core.dtype)

    def __len__(self) -> int:
        return len(self._core)

    def __repr__(self) -> str:
        return (
            f"<zorder.BVH of {len(self)} {self.kind}, {self.dtype}, {self.morton_bits}-bit Morton codes, "
            f"built in {self.timings['total']:.3f} ms>"
        )
