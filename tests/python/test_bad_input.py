"""Bad input: every case raises the documented exception type with a message
naming the offending argument, and none of them crashes the interpreter."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import zorder


B = zorder.BVH
RNG = np.random.default_rng(99)
P64 = RNG.random((50, 3))
P32 = P64.astype(np.float32)
V64 = RNG.random((40, 3))
F32 = RNG.integers(0, 40, (30, 3)).astype(np.int32)


def with_value(a, index, value):
    a = a.copy()
    a[index] = value
    return a


# (id, callable, exception type, names that must appear in the message)
CASES = []


def case(name, exc, names, fn):
    CASES.append(pytest.param(fn, exc, names, id=name))


# -- NaN / inf ----------------------------------------------------------------
for dt in (np.float32, np.float64):
    P = P64.astype(dt)
    V = V64.astype(dt)
    dn = np.dtype(dt).name
    for bad in (np.nan, np.inf, -np.inf):
        bn = str(bad)
        for idx in [(0, 0), (17, 1), (49, 2)]:
            case(f"points-{bn}-{idx}-{dn}", ValueError, ["points"],
                 lambda P=P, idx=idx, bad=bad: B.from_points(with_value(P, idx, bad)))
            case(f"lower-{bn}-{idx}-{dn}", ValueError, ["lower"],
                 lambda P=P, idx=idx, bad=bad: B.from_boxes(with_value(P, idx, bad), P + 1))
            case(f"upper-{bn}-{idx}-{dn}", ValueError, ["upper"],
                 lambda P=P, idx=idx, bad=bad: B.from_boxes(P, with_value(P + 1, idx, bad)))
        # a vertex referenced by a face, in every corner and on every axis
        # (NaN must not be hidden by the min/max of the triangle's box)
        for corner in range(3):
            for axis in range(3):
                v_idx = int(F32[5, corner])
                case(f"vertices-{bn}-corner{corner}-axis{axis}-{dn}", ValueError, ["vertices"],
                     lambda V=V, bad=bad, v_idx=v_idx, axis=axis: B.from_triangles(with_value(V, (v_idx, axis), bad),
                                                                                 F32))
        # single triangle, bad value in its last corner
        case(f"vertices-{bn}-single-{dn}", ValueError, ["vertices"],
             lambda V=V, bad=bad: B.from_triangles(with_value(V[:3], (2, 0), bad), np.array([[0, 1, 2]], np.int32)))
        case(f"points-{bn}-30bit-{dn}", ValueError, ["points"],
             lambda P=P, bad=bad: B.from_points(with_value(P, (3, 0), bad), morton_bits=30, threads=1))
        case(f"points-{bn}-n1-{dn}", ValueError, ["points"],
             lambda P=P, bad=bad: B.from_points(with_value(P[:1], (0, 1), bad)))
    # all NaN
    case(f"points-allnan-{dn}", ValueError, ["points"], lambda P=P: B.from_points(np.full_like(P, np.nan)))

# NaN in both lower and upper names at least one of them
case("lower-and-upper-nan", ValueError, [("lower", "upper")],
     lambda: B.from_boxes(with_value(P64, (2, 2), np.nan), with_value(P64 + 1, (2, 2), np.nan)))

# -- lower > upper -----------------------------------------------------------
for dt in (np.float32, np.float64):
    P = P64.astype(dt)
    dn = np.dtype(dt).name
    for axis in range(3):
        case(f"lower-gt-upper-axis{axis}-{dn}", ValueError, [("lower", "upper")],
             lambda P=P, axis=axis: B.from_boxes(P, with_value(P, (10, axis), P[10, axis] - 1e-3)))
    case(f"lower-gt-upper-swapped-{dn}", ValueError, [("lower", "upper")],
         lambda P=P: B.from_boxes(P + 1, P))

# -- shapes ------------------------------------------------------------------
for shape in [(50, 2), (50, 4), (50,), (3,), (50, 3, 1), (1, 50, 3), (3, 50), ()]:
    sid = "x".join(map(str, shape)) or "scalar"
    arr = np.zeros(shape)
    case(f"points-shape-{sid}", ValueError, ["points"], lambda arr=arr: B.from_points(arr))
    case(f"lower-shape-{sid}", ValueError, ["lower"], lambda arr=arr: B.from_boxes(arr, arr))
    case(f"upper-shape-{sid}", ValueError, ["upper"], lambda arr=arr: B.from_boxes(P64, arr))
    case(f"vertices-shape-{sid}", ValueError, ["vertices"], lambda arr=arr: B.from_triangles(arr, F32))
    iarr = np.zeros(shape, dtype=np.int32)
    case(f"faces-shape-{sid}", ValueError, ["faces"], lambda iarr=iarr: B.from_triangles(V64, iarr))
case("points-ragged-list", (ValueError, TypeError), ["points"], lambda: B.from_points([[0, 0, 0], [1, 1]]))

# -- mismatched lower / upper --------------------------------------------------
case("upper-shorter", ValueError, ["upper"], lambda: B.from_boxes(P64, P64[:-1] + 1))
case("upper-longer", ValueError, ["upper"], lambda: B.from_boxes(P64[:-1], P64 + 1))
case("upper-dtype-f32", TypeError, ["upper"], lambda: B.from_boxes(P64, P32 + 1))
case("upper-dtype-f64", TypeError, ["upper"], lambda: B.from_boxes(P32, P64 + 1))

# -- dtypes --------------------------------------------------------------------
BAD_COORD_DTYPES = [np.int32, np.int64, np.uint8, np.bool_, np.complex64, np.complex128, np.float16, object]
for dt in BAD_COORD_DTYPES:
    dn = np.dtype(dt).name
    arr = P64.astype(dt) if dt is not object else np.array(P64.tolist(), dtype=object)
    case(f"points-dtype-{dn}", TypeError, ["points"], lambda arr=arr: B.from_points(arr))
    case(f"lower-dtype-{dn}", TypeError, ["lower"], lambda arr=arr: B.from_boxes(arr, arr))
    case(f"upper-dtype-{dn}", TypeError, ["upper"], lambda arr=arr: B.from_boxes(P64, arr))
    case(f"vertices-dtype-{dn}", TypeError, ["vertices"], lambda arr=arr: B.from_triangles(arr, F32))
case("points-strings", TypeError, ["points"], lambda: B.from_points(np.array([["a", "b", "c"]])))
case("points-none", (TypeError, ValueError), ["points"], lambda: B.from_points(None))
case("points-str", TypeError, ["points"], lambda: B.from_points("abc"))
case("points-list-of-str", TypeError, ["points"], lambda: B.from_points([["a", "b", "c"]]))

for dt in [np.bool_, np.float32, np.float64, np.complex128, object, "U3"]:
    dn = np.dtype(dt).name
    arr = F32.astype(dt) if dt is not object else np.array(F32.tolist(), dtype=object)
    case(f"faces-dtype-{dn}", TypeError, ["faces"], lambda arr=arr: B.from_triangles(V64, arr))
case("faces-list-of-floats", TypeError, ["faces"], lambda: B.from_triangles(V64, [[0.0, 1.0, 2.0]]))
case("faces-none", (TypeError, ValueError), ["faces"], lambda: B.from_triangles(V64, None))

# -- face index ranges ----------------------------------------------------------
for fdt in [np.int32, np.int64, np.int16, np.int8]:
    dn = np.dtype(fdt).name
    for pos in [(0, 0), (29, 2), (13, 1)]:
        case(f"faces-negative-{dn}-{pos}", ValueError, ["faces"],
             lambda fdt=fdt, pos=pos: B.from_triangles(V64, with_value(F32, pos, -1).astype(fdt)))
        case(f"faces-too-big-{dn}-{pos}", ValueError, ["faces"],
             lambda fdt=fdt, pos=pos: B.from_triangles(V64, with_value(F32, pos, 40).astype(fdt)))
    case(f"faces-min-{dn}", ValueError, ["faces"],
         lambda fdt=fdt: B.from_triangles(V64, with_value(F32.astype(fdt), (7, 0), np.iinfo(fdt).min)))
    case(f"faces-max-{dn}", ValueError, ["faces"],
         lambda fdt=fdt: B.from_triangles(V64, with_value(F32.astype(fdt), (7, 0), np.iinfo(fdt).max)))
for fdt in [np.uint32, np.uint64, np.uint16, np.uint8]:
    dn = np.dtype(fdt).name
    case(f"faces-too-big-{dn}", ValueError, ["faces"],
         lambda fdt=fdt: B.from_triangles(V64, with_value(F32, (4, 1), 40).astype(fdt)))
    case(f"faces-max-{dn}", ValueError, ["faces"],
         lambda fdt=fdt: B.from_triangles(V64, with_value(F32.astype(fdt), (7, 2), np.iinfo(fdt).max)))
# int64 values that would wrap into a valid int32 index when narrowed
for val in [2**31, 2**32, 2**32 + 5, 2**31 - 1, -(2**32) + 3, 2**63 - 1, -(2**63)]:
    case(f"faces-int64-{val}", ValueError, ["faces"],
         lambda val=val: B.from_triangles(V64, with_value(F32.astype(np.int64), (3, 0), val)))
case("faces-uint64-2^32+1", ValueError, ["faces"],
     lambda: B.from_triangles(V64, with_value(F32.astype(np.uint64), (3, 0), 2**32 + 1)))
# out of range only via a non-contiguous view
case("faces-strided-out-of-range", ValueError, ["faces"],
     lambda: B.from_triangles(V64, np.repeat(with_value(F32, (9, 2), 1000), 2, axis=0)[::2]))

# -- empty ----------------------------------------------------------------------
for dt in (np.float32, np.float64):
    dn = np.dtype(dt).name
    e = np.zeros((0, 3), dtype=dt)
    case(f"points-empty-{dn}", ValueError, ["points"], lambda e=e: B.from_points(e))
    case(f"lower-empty-{dn}", ValueError, ["lower"], lambda e=e: B.from_boxes(e, e))
    case(f"vertices-empty-{dn}", ValueError, ["vertices"], lambda e=e: B.from_triangles(e, F32))
case("faces-empty", ValueError, ["faces"], lambda: B.from_triangles(V64, np.zeros((0, 3), np.int32)))
case("faces-empty-int64", ValueError, ["faces"], lambda: B.from_triangles(V64, np.zeros((0, 3), np.int64)))
case("points-empty-list", (ValueError, TypeError), ["points"], lambda: B.from_points([]))

# -- too many primitives (no memory used; the check must precede any copy) ----
HUGE = 2**31
for dt in (np.float32, np.float64):
    dn = np.dtype(dt).name
    big = np.broadcast_to(np.zeros((1, 3), dtype=dt), (HUGE, 3))
    case(f"points-2^31-{dn}", ValueError, ["points"], lambda big=big: B.from_points(big))
    case(f"lower-2^31-{dn}", ValueError, ["lower"], lambda big=big: B.from_boxes(big, big))
big64 = np.broadcast_to(np.zeros((1, 3)), (HUGE, 3))
case("points-2^32", ValueError, ["points"], lambda: B.from_points(np.broadcast_to(np.zeros((1, 3)), (2**32, 3))))
case("points-2^31-strided", ValueError, ["points"],
     lambda: B.from_points(np.broadcast_to(np.zeros((1, 3)), (HUGE, 3)).T.T))
case("faces-2^31-int32", ValueError, ["faces"],
     lambda: B.from_triangles(V64, np.broadcast_to(np.zeros((1, 3), np.int32), (HUGE, 3))))
case("faces-2^31-int64", ValueError, ["faces"],
     lambda: B.from_triangles(V64, np.broadcast_to(np.zeros((1, 3), np.int64), (HUGE, 3))))
case("upper-2^31-mismatch", ValueError, ["upper"], lambda: B.from_boxes(P64, big64))

# -- options --------------------------------------------------------------------
for mb in [0, 1, 29, 31, 32, 62, 64, -30, 10**20]:
    case(f"morton_bits-{mb}", ValueError, ["morton_bits"], lambda mb=mb: B.from_points(P64, morton_bits=mb))
for mb in [30.0, 63.0, "63", None, True, False, [30], np.float64(30)]:
    case(f"morton_bits-{mb!r}", TypeError, ["morton_bits"], lambda mb=mb: B.from_points(P64, morton_bits=mb))
for th in [0, -1, -(2**40)]:
    case(f"threads-{th}", ValueError, ["threads"], lambda th=th: B.from_points(P64, threads=th))
for th in [1.0, 2.5, "2", True, False, [2], np.float32(2)]:
    case(f"threads-{th!r}", TypeError, ["threads"], lambda th=th: B.from_points(P64, threads=th))
# options are checked for every builder (threads=0 and morton_bits=31 for each
# builder: rows of the table in docs/reliability.md, test_bad_input_table.py)
case("triangles-morton_bits-str", TypeError, ["morton_bits"], lambda: B.from_triangles(V64, F32, morton_bits="x"))
# keyword-only options
case("positional-morton_bits", TypeError, [], lambda: B.from_points(P64, 30))


def _check_message(msg: str, names) -> None:
    for name in names:
        alts = name if isinstance(name, tuple) else (name,)
        assert any(a in msg for a in alts), f"message {msg!r} does not name {alts}"


@pytest.mark.parametrize("fn, exc, names", CASES)
def test_bad_input(fn, exc, names):
    with pytest.raises(exc) as info:
        fn()
    _check_message(str(info.value), names)


def test_errors_leave_library_usable():
    for p in CASES[:50]:
        fn = p.values[0]
        try:
            fn()
        except (TypeError, ValueError):
            pass
    t = B.from_points(P64)
    assert len(t) == 50


def test_first_bad_primitive_is_reported():
    p = P64.copy()
    p[31, 1] = np.nan
    p[7, 0] = np.inf
    with pytest.raises(ValueError) as info:
        B.from_points(p)
    assert "7" in str(info.value)


def test_faces_index_equal_to_num_vertices_rejected_int32():
    f = F32.copy()
    f[0, 0] = V64.shape[0]  # == V: one past the end
    with pytest.raises(ValueError, match="faces"):
        B.from_triangles(V64, f)


def test_faces_max_valid_index_accepted():
    for fdt in (np.int32, np.int64, np.uint32):
        f = F32.copy()
        f[0] = V64.shape[0] - 1
        t = B.from_triangles(V64, f.astype(fdt))
        assert len(t) == F32.shape[0]


def test_no_interpreter_crash_subprocess():
    """Run every bad input in a fresh interpreter: a segfault/abort there
    would otherwise take the whole pytest session down."""
    script = textwrap.dedent(
        """
        import sys
        sys.path.insert(0, %r)
        import test_bad_input as m
        bad = []
        for p in m.CASES:
            fn, exc, names = p.values
            try:
                fn()
            except exc:
                pass
            except BaseException as e:
                bad.append((p.id, repr(e)))
            else:
                bad.append((p.id, "no exception"))
        print("DONE", len(m.CASES), len(bad))
        """
    ) % (str(__import__("pathlib").Path(__file__).parent),)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"interpreter died (rc={r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    assert "DONE" in r.stdout


# The message must describe the actual problem: a non-finite coordinate in
# `lower` (or `upper`), not "lower > upper". +inf in lower / -inf in upper
# also makes lower > upper on that axis; the core must still name the
# non-finite argument.
def _nonfinite_check(which, value, dt):
    lo, hi = P64.astype(dt), (P64 + 1).astype(dt)
    args = (with_value(lo, (4, 1), value), hi) if which == "lower" else (lo, with_value(hi, (4, 1), value))
    with pytest.raises(ValueError) as info:
        B.from_boxes(*args)
    msg = str(info.value)
    assert msg.startswith(which + ":") and "finite" in msg and "lower > upper" not in msg, msg


@pytest.mark.parametrize("dt", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("which, value", [("lower", -np.inf), ("lower", np.nan), ("upper", np.inf),
                                          ("upper", np.nan)])
def test_nonfinite_box_message_precise(which, value, dt):
    _nonfinite_check(which, value, dt)


@pytest.mark.parametrize("dt", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("which, value", [("lower", np.inf), ("upper", -np.inf)])
def test_inf_that_also_inverts_box_message_precise(which, value, dt):
    _nonfinite_check(which, value, dt)
