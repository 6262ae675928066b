"""zorder.distributed — BVHs and k-d trees over the ranks of an MPI
communicator (mpi4py), on the single-node engine (C++: zorder/distributed.hpp).

    from mpi4py import MPI
    import zorder.distributed as zd
    tree = zd.KDTree(MPI.COMM_WORLD, my_points)      # every rank its own points
    d, i = tree.query(my_queries, k=8)               # global ids over all ranks

Every method is collective: each rank passes its own primitives or queries
(possibly none) and gets the answers to its own queries. Global ids number the
ranks' inputs concatenated in rank order (rank r's primitive i is
``offset_r + i``), and the answers are bit-identical to a single-process
build and query of that concatenation. Bad input on one rank raises the same
error, naming the argument and the rank, on every rank. docs/distributed.md
has the design and measurements.
"""
from __future__ import annotations

import numpy as np

_INSTALL = (
    "zorder.distributed needs MPI and mpi4py: install an MPI (e.g. Debian's libopenmpi-dev and openmpi-bin), "
    "then mpi4py built against it (pip install --no-binary mpi4py mpi4py), then reinstall zorder with its "
    "zorder._mpi extension (pip install . -C cmake.define.ZORDER_MPI=ON)"
)

try:
    from mpi4py import MPI as _MPI
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(f"{_INSTALL} (mpi4py is not importable: {e})") from e
try:
    from . import _mpi
except ImportError as e:  # pragma: no cover - depends on how zorder was built
    raise ImportError(f"{_INSTALL} (this zorder was built without MPI: {e})") from e

if _mpi.library_version().split("\n")[0].strip() != _MPI.Get_library_version().split("\n")[0].strip():
    raise ImportError(
        f"{_INSTALL}: mpi4py uses another MPI library ({_MPI.Get_library_version().splitlines()[0]!r}) than "
        f"zorder._mpi ({_mpi.library_version().splitlines()[0]!r})"
    )

from . import _common, _validate  # noqa: E402

__all__ = ["BVH", "KDTree"]

PARTITIONS = ("morton", "none")


def _agreed(comm, fn):
    """Run this rank's checks fn(); if any rank's raised TypeError or
    ValueError, raise the lowest such rank's on every rank (with the rank
    named), so that no rank goes on into an exchange the others never enter."""
    err, out = None, None
    try:
        out = fn()
    except (TypeError, ValueError) as e:
        err = (type(e).__name__, str(e))
    errs = comm.allgather(err)
    for r, e in enumerate(errs):
        if e is not None:
            cls = TypeError if e[0] == "TypeError" else ValueError
            raise cls(f"{e[1]} (on rank {r} of {comm.Get_size()})")
    return out


def _comm(comm):
    if not isinstance(comm, _MPI.Comm) or comm == _MPI.COMM_NULL:
        raise TypeError(f"comm: expected an mpi4py communicator, got {comm!r}")
    if comm.Is_inter():
        raise TypeError("comm: expected an intracommunicator")
    return comm


def _rows(name: str, a, dtype=None) -> np.ndarray:
    """_validate.coords, but a rank may hold no primitive: an (0, 3) array."""
    if isinstance(a, np.ndarray) and a.ndim == 2 and a.shape == (0, 3) and a.dtype in _validate.FLOAT_DTYPES:
        if dtype is not None and a.dtype != dtype:
            raise TypeError(f"{name}: dtype {a.dtype} differs from the other coordinate array's {np.dtype(dtype)}")
        return np.ascontiguousarray(a)
    return _validate.coords(name, a, dtype)


def _options(morton_bits, partition, samples_per_rank, method, threads):
    if not isinstance(partition, str) or partition not in PARTITIONS:
        raise ValueError(f"partition: expected 'morton' or 'none', got {partition!r}")
    if isinstance(samples_per_rank, bool) or not isinstance(samples_per_rank, (int, np.integer)):
        raise TypeError(f"samples_per_rank: expected an int >= 1, got {samples_per_rank!r}")
    if not 1 <= samples_per_rank <= 2**31 - 1:
        raise ValueError(f"samples_per_rank: must be in 1..2**31-1, got {samples_per_rank}")
    return (_validate.morton_bits(morton_bits), partition, int(samples_per_rank), _validate.method(method),
            _validate.threads(threads))


class _Tree:
    """What the distributed BVH and k-d tree share: the build's facts."""

    __slots__ = ("_core", "_comm")

    def __init__(self, comm, core):
        self._comm = comm  # kept alive with the tree: the core holds its handle
        self._core = core

    @property
    def comm(self):
        return self._comm

    @property
    def n(self) -> int:
        """Primitives over all ranks."""
        return self._core.size

    def __len__(self) -> int:
        return self._core.size

    @property
    def local_size(self) -> int:
        """Primitives held by this rank after the partition."""
        return self._core.local_size

    @property
    def local_ids(self) -> np.ndarray:
        """Global ids of the primitives this rank holds, ascending."""
        return self._core.local_ids

    @property
    def domain(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower corner, upper corner) of the Morton cube shared by every rank."""
        return _common.domain(self._core)

    @property
    def morton_domain(self) -> tuple[np.ndarray, float]:
        """(lower corner, side) of the shared cube: ``domain=`` for a single-node tree in the same code space."""
        return _common.morton_domain(self._core)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self._core.dtype)

    @property
    def morton_bits(self) -> int:
        return self._core.morton_bits

    @property
    def timings(self) -> dict[str, float]:
        """This rank's milliseconds per phase: bounds, sample_sort, exchange, local_build, top_tree, total."""
        return self._core.timings

    @property
    def traffic(self) -> dict[str, int]:
        """Bytes this rank handed to MPI per phase of the build (counted, not estimated)."""
        return self._core.traffic

    @property
    def last_query(self) -> dict:
        """This rank's last query: ms, bytes, query records forwarded (k-NN: of which second_round), ghosts sent."""
        return self._core.last_query

    def _knn(self, name, x, k, distance_upper_bound, threads):
        def check():
            q, single = _validate.query_points(name, x)
            _validate.no_nan(name, q)
            return (q, single, _validate.neighbours(k),
                    _validate.upper_bound("distance_upper_bound", distance_upper_bound))

        q, single, k, bound = _agreed(self._comm, check)
        d, i = self._core.knn(q, k, bound, threads)
        return _common.scipy_knn_shape(d, i, k, single)

    def _radius(self, name, x, r, threads):
        def check():
            q, _ = _validate.query_points(name, x)
            _validate.no_nan(name, q)
            return q, _validate.radii("r", r, q.shape[0])

        q, rr = _agreed(self._comm, check)
        return self._core.radius(q, rr, threads)


class BVH(_Tree):
    """A BVH over primitives spread over the ranks of ``comm``.

    Build it with :meth:`from_boxes`, :meth:`from_triangles` or
    :meth:`from_points`; the queries are those of :class:`zorder.BVH`, with
    global int64 ids (an input over many ranks may exceed int32), every list
    sorted. ``partition``: 'morton' (default: a sample sort along the Morton
    curve gives each rank a contiguous, balanced range of it) or 'none' (each
    rank keeps its primitives). ``samples_per_rank``: the sample sort's regular
    samples per rank.
    """

    __slots__ = ()

    @classmethod
    def from_points(cls, comm, points, *, morton_bits: int = 63, partition: str = "morton",
                    samples_per_rank: int = 256, method: str | None = None, threads: int | None = None) -> "BVH":
        """BVH over each rank's points (n_r, 3) (n_r may be 0)."""
        comm = _comm(comm)
        pts, opts = _agreed(comm, lambda: (_rows("points", points),
                                           _options(morton_bits, partition, samples_per_rank, method, threads)))
        return cls(comm, _mpi.build_points(comm.py2f(), pts, *opts, False))

    @classmethod
    def from_boxes(cls, comm, lower, upper, *, morton_bits: int = 63, partition: str = "morton",
                   samples_per_rank: int = 256, method: str | None = None, threads: int | None = None) -> "BVH":
        """BVH over each rank's boxes, (n_r, 3) lower and upper corners."""
        comm = _comm(comm)

        def check():
            lo = _rows("lower", lower)
            hi = _rows("upper", upper, dtype=lo.dtype)
            if hi.shape != lo.shape:
                raise ValueError(f"upper: shape {hi.shape} differs from lower's {lo.shape}")
            return lo, hi, _options(morton_bits, partition, samples_per_rank, method, threads)

        lo, hi, opts = _agreed(comm, check)
        return cls(comm, _mpi.build_boxes(comm.py2f(), lo, hi, *opts))

    @classmethod
    def from_triangles(cls, comm, vertices, faces, *, morton_bits: int = 63, partition: str = "morton",
                       samples_per_rank: int = 256, method: str | None = None,
                       threads: int | None = None) -> "BVH":
        """BVH over each rank's mesh: vertices (V_r, 3), faces (F_r, 3) indices into that rank's vertices.
        Triangle ids are global face ids (rank r's face j is offset_r + j)."""
        comm = _comm(comm)

        def check():
            v = _rows("vertices", vertices)
            f = np.asarray(faces)
            if f.ndim == 2 and f.shape == (0, 3) and np.issubdtype(f.dtype, np.integer):
                f = np.ascontiguousarray(f, dtype=np.int32)
            else:
                f = _validate.faces("faces", f, v.shape[0])
            return v, f, _options(morton_bits, partition, samples_per_rank, method, threads)

        v, f, opts = _agreed(comm, check)
        return cls(comm, _mpi.build_triangles(comm.py2f(), v, f, *opts))

    @property
    def kind(self) -> str:
        """'boxes', 'triangles' or 'points'."""
        return self._core.kind

    def nearest(self, points, k: int = 1, *, distance_upper_bound: float = np.inf, threads: int | None = None):
        """:meth:`zorder.BVH.nearest` over all ranks, for this rank's query points: ``(distances, indices)``
        in scipy's shapes, global ids; missing neighbours are distance inf and index n."""
        return self._knn("points", points, k, distance_upper_bound, _validate.threads(threads))

    def query_radius(self, points, r, *, threads: int | None = None):
        """:meth:`zorder.BVH.query_radius` over all ranks: CSR ``(offsets, indices)``, global int64 ids,
        each query's ascending."""
        return self._radius("points", points, r, _validate.threads(threads))

    def query_boxes(self, lower, upper, *, threads: int | None = None):
        """:meth:`zorder.BVH.query_boxes` over all ranks: CSR of global ids, each query's ascending."""
        dt = self.dtype

        def check():
            lo, hi = _validate.query_boxes(lower, upper)
            return _common.round_outwards(lo, hi, dt)

        lo, hi = _agreed(self._comm, check)
        f = self._core.query_boxes_f32 if dt == np.float32 else self._core.query_boxes_f64
        return f(lo, hi, _validate.threads(threads))

    def overlap_pairs(self, *, threads: int | None = None) -> np.ndarray:
        """The broad phase over all ranks: every pair (i, j), i < j, of overlapping boxes, once, as an
        (P_r, 2) int64 array sorted lexicographically: this rank gets the pairs whose i its input held, so
        the ranks' arrays in rank order are :meth:`zorder.BVH.overlap_pairs` of the concatenated input."""
        return self._core.overlap_pairs(_validate.threads(threads))

    def __repr__(self) -> str:
        return (f"<zorder.distributed.BVH of {self.n} {self.kind} over {self._core.ranks} ranks, "
                f"{self.local_size} on rank {self._core.rank}>")


class KDTree(_Tree):
    """A k-d tree over points spread over the ranks of ``comm``, with the
    queries of :class:`zorder.KDTree` (scipy.spatial.cKDTree's shapes) over
    all ranks and global ids. ``partition`` and ``samples_per_rank`` as in
    :class:`BVH`."""

    __slots__ = ()

    def __init__(self, comm, points, *, morton_bits: int = 63, partition: str = "morton",
                 samples_per_rank: int = 256, threads: int | None = None):
        comm = _comm(comm)
        pts, opts = _agreed(comm, lambda: (_rows("points", points),
                                           _options(morton_bits, partition, samples_per_rank, None, threads)))
        super().__init__(comm, _mpi.build_points(comm.py2f(), pts, *opts, True))

    def query(self, x, k=1, *, distance_upper_bound=np.inf, workers=None):
        """The k nearest points over all ranks to each of this rank's queries: ``(distances, indices)``
        as :meth:`zorder.KDTree.query`, global ids (missing: inf and n)."""
        return self._knn("x", x, k, distance_upper_bound, _agreed(self._comm, lambda: _validate.thread_count(workers, None)))

    def query_ball_point(self, x, r, *, workers=None, return_lists=False):
        """The points over all ranks within r (<= r) of each query: CSR ``(offsets, indices)`` of global
        ids, each query's ascending (scipy's return_sorted=True), or with ``return_lists`` scipy's lists."""
        threads = _agreed(self._comm, lambda: _validate.thread_count(workers, None))
        q_single = np.ndim(x) == 1
        off, idx = self._radius("x", x, r, threads)
        if not return_lists:
            return off, idx
        lists = [idx[off[j]:off[j + 1]].tolist() for j in range(len(off) - 1)]
        if q_single:
            return lists[0]
        out = np.empty(len(lists), dtype=object)
        out[:] = lists
        return out

    def query_pairs(self, r, *, workers=None) -> np.ndarray:
        """Every pair (i, j), i < j, within r over all ranks, once, as (P_r, 2) int64 rows sorted
        lexicographically; this rank gets the pairs whose i its input held (the ranks' arrays in rank
        order are :meth:`zorder.KDTree.query_pairs` of the concatenated input). r must agree on all ranks."""
        def check():
            rr = _validate.real("r", r)
            if np.isnan(rr) or rr < 0:
                raise ValueError(f"r: must be >= 0, got {rr}")
            return rr, _validate.thread_count(workers, None)

        rr, threads = _agreed(self._comm, check)
        return self._core.pairs(rr, threads)

    def __repr__(self) -> str:
        return (f"<zorder.distributed.KDTree of {self.n} points over {self._core.ranks} ranks, "
                f"{self.local_size} on rank {self._core.rank}>")
