#!/usr/bin/env python3
"""Huge inputs: build 10M- and 50M-primitive trees, spot-check them against the
contract, and measure peak memory per primitive.

    python scripts/huge.py                    # the standard run (docs/reliability.md): 10M and 50M
    python scripts/huge.py --sizes 1000000    # a quick run
    python scripts/huge.py memory             # peak RSS vs the refusal estimate, every structure, 1M-10M
    python scripts/huge.py peak KIND N DTYPE BITS [MAX_LEVEL] [--method apetrei]   # one measured build

Every build runs in a fresh interpreter, so its peak is its own: the peak is
the process's high-water RSS (VmHWM, reset through /proc/self/clear_refs just
before the build) minus its RSS then, so the input arrays are not counted.
The estimate is the one the library refuses against (include/zorder/detail/
memory.hpp), read back from the refusal message under
ZORDER_MEMORY_LIMIT_BYTES=1; that refused build must not raise the peak (the
check comes before any allocation).

Spot checks (on 1000 random internal nodes, or nodes of the octree): every
box is exactly the union of its children's; the children's sorted-key ranges
partition the parent's and the node's index is one end of its range; parent
links agree; the Morton codes are sorted with ties by input index and, for
sampled leaves, equal to the reference encoding (tests/python/reference.py);
`order` is a permutation and leaf boxes are the primitives'. Octree: each
sampled node's points lie in its cell, its children's counts and first
indices partition its range, levels and codes follow parent to child. k-d
tree: the sampled planes separate the subtrees, and k-NN of sampled queries
equals brute force.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "python"))


# ---------------------------------------------------------------------------
# one measured build (a fresh process)
# ---------------------------------------------------------------------------
def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM to the current RSS (Linux >= 4.0)


def make_input(kind: str, n: int, dt, seed: int = 1):
    rng = np.random.default_rng(seed)
    if kind in ("points", "kdtree", "octree"):
        return (rng.random((n, 3), dtype=dt),)
    if kind == "boxes":
        lo = rng.random((n, 3), dtype=dt)
        hi = lo + rng.random((n, 3), dtype=dt) * dt(1e-3)
        return lo, hi
    if kind == "triangles":
        v = rng.random((max(3, n // 2), 3), dtype=dt)
        f = rng.integers(0, v.shape[0], (n, 3), dtype=np.int32)
        return v, f
    raise ValueError(kind)


def build(kind, args, bits, level=None, threads=None, method=None):
    import zorder

    m = {} if method is None else {"method": method}
    if kind == "points":
        return zorder.BVH.from_points(*args, morton_bits=bits, threads=threads, **m)
    if kind == "boxes":
        return zorder.BVH.from_boxes(*args, morton_bits=bits, threads=threads, **m)
    if kind == "triangles":
        return zorder.BVH.from_triangles(*args, morton_bits=bits, threads=threads, **m)
    if kind == "kdtree":
        return zorder.KDTree(*args, morton_bits=bits, threads=threads)
    if kind == "octree":
        return zorder.Octree(*args, morton_bits=bits, max_level=level, threads=threads)
    raise ValueError(kind)


GIB = 2.0**30
_NEED = re.compile(r"needs about ([0-9.e+-]+) GiB")


def peak(kind: str, n: int, dtype: str, bits: int, level=None, check: bool = False, method=None) -> dict:
    dt = np.dtype(dtype).type
    args = make_input(kind, n, dt)
    import gc

    gc.collect()
    _reset_peak()
    base = _status_kb("VmRSS")
    t0 = time.perf_counter()
    tree = build(kind, args, bits, level, method=method)
    seconds = time.perf_counter() - t0
    peak_bytes = (_status_kb("VmHWM") - base) * 1024
    # the estimate, from a refused build, which must allocate nothing (the
    # octree refuses once its node count is known, after its first phase)
    gc.collect()
    _reset_peak()
    base = _status_kb("VmRSS")
    os.environ["ZORDER_MEMORY_LIMIT_BYTES"] = "1"
    try:
        build(kind, args, bits, level, method=method)
        estimate = None
    except ValueError as e:
        m = _NEED.search(str(e))
        estimate = float(m.group(1)) * GIB if m else None
    finally:
        del os.environ["ZORDER_MEMORY_LIMIT_BYTES"]
    refused_growth = (_status_kb("VmHWM") - base) * 1024
    out = {"kind": kind, "n": n, "dtype": dtype, "bits": bits, "seconds": seconds, "peak": peak_bytes,
           "estimate": estimate, "refused_growth": refused_growth}
    out["stages_ms"] = {k: round(v, 1) for k, v in tree.timings.items()}
    if kind == "octree":
        out["nodes"] = len(tree)
        out["max_level"] = tree.max_level
    if check:
        t0 = time.perf_counter()
        out["checks"] = spot_check(kind, tree, args, bits)
        out["check_seconds"] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------------------
# spot checks
# ---------------------------------------------------------------------------
def _prim_boxes(kind, args):
    if kind in ("points", "kdtree"):
        return args[0], args[0]
    if kind == "boxes":
        return args
    v, f = args
    tri = v[f]  # (n, 3, 3): only used on samples below
    return tri.min(axis=1), tri.max(axis=1)


def _range(ch, n, node):
    """(first, last) sorted leaf positions under a node, by walking to its
    leftmost and rightmost leaves."""
    a = b = node
    while a < n - 1:
        a = ch[a, 0]
    while b < n - 1:
        b = ch[b, 1]
    return a - (n - 1), b - (n - 1)


def check_bvh(tree, kind, args, bits, rng, samples=1000) -> list[str]:
    import reference as ref

    done = []
    n = len(tree)
    ch, par, lo, hi = tree.children, tree.parent, tree.lower, tree.upper
    order, morton = tree.order, tree.morton
    assert par[0] == -1
    # Morton order: sorted, ties by input index (full arrays, vectorised)
    assert np.all(morton[1:] >= morton[:-1]), "Morton codes not sorted"
    eq = morton[1:] == morton[:-1]
    assert np.all(order[1:][eq] > order[:-1][eq]), "equal codes not ordered by input index"
    seen = np.zeros(n, dtype=bool)
    seen[order] = True
    assert seen.all(), "order is not a permutation"
    del seen, eq
    done.append("codes sorted (ties by index), order a permutation [all]")
    # parent links of every child
    assert np.array_equal(par[ch[:, 0]], np.arange(n - 1, dtype=np.int32))
    assert np.array_equal(par[ch[:, 1]], np.arange(n - 1, dtype=np.int32))
    done.append("parent[children[i]] == i [all]")
    # sampled internal nodes
    nodes = rng.choice(n - 1, size=min(samples, n - 1), replace=False)
    for i in nodes:
        l, r = ch[i]
        assert np.array_equal(lo[i], np.minimum(lo[l], lo[r])) and np.array_equal(hi[i], np.maximum(hi[l], hi[r])), \
            f"node {i}: box is not the union of its children"
        f, la = _range(ch, n, i)
        lf, ll = _range(ch, n, l)
        rf, rl = _range(ch, n, r)
        assert lf == f and rl == la and ll + 1 == rf, f"node {i}: children's ranges do not partition [{f}, {la}]"
        assert i in (f, la), f"node {i}: index is not an end of its range [{f}, {la}]"
    done.append(f"box == union of children, children's ranges partition the parent's, index an end [{len(nodes)} nodes]")
    # sampled leaves: primitive boxes and reference Morton codes
    leaves = rng.choice(n, size=min(samples, n), replace=False)
    plo, phi = _prim_boxes(kind, args) if kind != "triangles" else (None, None)
    if kind == "triangles":
        v, fc = args
        tri = v[fc[order[leaves]]]
        slo, shi = tri.min(axis=1), tri.max(axis=1)
    else:
        slo, shi = plo[order[leaves]], phi[order[leaves]]
    assert np.array_equal(lo[n - 1 + leaves], slo) and np.array_equal(hi[n - 1 + leaves], shi), "leaf box differs"
    # the reference domain needs every key point; computed in chunks
    dlo, side = _domain(kind, args)
    c = ref.key_points(slo, shi)
    b = ref.AXIS_BITS[bits]
    dt = slo.dtype
    if side == 0:
        q = np.zeros_like(c, dtype=np.uint64)
    else:
        t = np.floor(((c - dlo) / side) * dt.type(2**b))
        q = np.clip(t, dt.type(0), dt.type(2**b - 1)).astype(np.uint64)
    codes = ref.interleave(q, bits)
    assert np.array_equal(morton[leaves], codes), "sampled Morton codes differ from the reference"
    done.append(f"leaf boxes and Morton codes == reference [{len(leaves)} leaves]")
    return done


def _domain(kind, args, chunk=1 << 22):
    """(lo, side) of the Morton cube, as reference.domain_reference, in chunks."""
    import reference as ref

    dt = args[0].dtype
    if kind == "triangles":
        v, f = args
        n = f.shape[0]
    else:
        n = args[0].shape[0]
    mn = np.full(3, np.inf, dtype=dt)
    mx = np.full(3, -np.inf, dtype=dt)
    for s in range(0, n, chunk):
        if kind == "triangles":
            tri = v[f[s:s + chunk]]
            c = ref.key_points(tri.min(axis=1), tri.max(axis=1))
        elif kind == "boxes":
            c = ref.key_points(args[0][s:s + chunk], args[1][s:s + chunk])
        else:
            c = args[0][s:s + chunk]
        mn = np.minimum(mn, c.min(axis=0))
        mx = np.maximum(mx, c.max(axis=0))
    return mn, dt.type((mx - mn).max())


def check_octree(t, points, rng, samples=1000) -> list[str]:
    done = []
    M = len(t)
    level, code, parent, children = t.level, t.code, t.parent, t.children
    first, count, order, lower, upper = t.first, t.count, t.order, t.lower, t.upper
    assert parent[0] == -1 and level[0] == 0 and first[0] == 0 and count[0] == t.n
    L = t.max_level
    lo64 = lower.astype(np.float64)
    tol = 8 * float(np.finfo(points.dtype).eps) * (float(np.abs(points).max()) + 1.0)
    for v in rng.choice(M, size=min(samples, M), replace=False):
        f, c = int(first[v]), int(count[v])
        p = points[order[f:f + c]].astype(np.float64)
        assert np.all(p >= lo64[v] - tol) and np.all(p <= upper[v].astype(np.float64) + tol), \
            f"octree node {v}: a point lies outside its cell"
        kids = children[v][children[v] >= 0]
        if level[v] == L:
            assert kids.size == 0 and t.is_leaf[v]
            continue
        assert kids.size >= 1 and not t.is_leaf[v]
        assert np.all(level[kids] == level[v] + 1) and np.all(parent[kids] == v)
        assert np.all(code[kids] >> np.uint64(3) == code[v])
        assert np.all((code[kids] & np.uint64(7)) == np.flatnonzero(children[v] >= 0))
        kf, kc = first[kids].astype(np.int64), count[kids].astype(np.int64)
        assert kf[0] == f and np.all(kf[1:] == kf[:-1] + kc[:-1]) and kc.sum() == c, \
            f"octree node {v}: children's point ranges do not partition its range"
    done.append(f"points in their cells, children partition ranges, levels/codes/parents consistent "
                f"[{min(samples, M)} nodes]")
    pts = rng.choice(t.n, size=min(samples, t.n), replace=False)
    leaf = t.point_leaf[pts]
    assert np.all(level[leaf] == L)
    p = points[pts].astype(np.float64)
    assert np.all(p >= lo64[leaf] - tol) and np.all(p <= upper[leaf].astype(np.float64) + tol)
    done.append(f"point_leaf: the leaf's cell holds the point [{len(pts)} points]")
    return done


def check_kdtree(kd, points, rng, samples=1000, queries=20, k=8) -> list[str]:
    done = []
    n = len(kd)
    ax, sv, ch = kd.split_axis, kd.split_value, kd.children
    nodes = rng.choice(n - 1, size=min(samples, n - 1), replace=False)
    nodes = nodes[ax[nodes] >= 0]
    a = ax[nodes].astype(np.int64)
    l, r = ch[nodes, 0], ch[nodes, 1]
    assert np.all(kd.upper[l, a] <= sv[nodes]) and np.all(kd.lower[r, a] >= sv[nodes]), "a plane does not separate"
    done.append(f"split planes separate the subtrees [{len(nodes)} nodes]")
    q = points[rng.choice(n, queries)].astype(np.float64) + rng.normal(size=(queries, 3)) * 1e-3
    d, i = kd.query(q, k=k)
    p64 = points.astype(np.float64)
    for j in range(queries):
        d2 = ((p64 - q[j]) ** 2).sum(axis=1)
        best = np.lexsort((np.arange(n), d2))[:k]
        assert np.array_equal(i[j], best) and np.array_equal(d[j], np.sqrt(d2[best])), f"k-NN of query {j} differs"
    done.append(f"k-NN (k={k}) == brute force [{queries} queries]")
    return done


def spot_check(kind, tree, args, bits) -> list[str]:
    rng = np.random.default_rng(7)
    if kind == "octree":
        return check_octree(tree, args[0], rng)
    if kind == "kdtree":
        return check_bvh(tree, "points", args, bits, rng) + check_kdtree(tree, args[0], rng)
    return check_bvh(tree, kind, args, bits, rng)


# ---------------------------------------------------------------------------
# drivers
# ---------------------------------------------------------------------------
def run_child(argv: list[str], timeout=3600) -> dict:
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), *argv], capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode != 0:
        return {"error": (r.stderr or r.stdout)[-2000:], "argv": argv}
    return json.loads(r.stdout.strip().splitlines()[-1])


def _row(r: dict) -> str:
    if "error" in r:
        return f"| {' '.join(r['argv'])} | FAILED: {r['error'].splitlines()[-1]} |"
    est = r["estimate"]
    ratio = f"{est / r['peak']:.2f}" if est and r["kind"] != "octree" else "-"
    extra = f" ({r['nodes']:,} nodes, level {r['max_level']})" if r["kind"] == "octree" else ""
    return (f"| {r['kind']}{extra} | {r['n']:,} | {r['dtype']} | {r['bits']} | {r['seconds']:.2f} | "
            f"{r['peak'] / GIB:.2f} | {r['peak'] / r['n']:.1f} | {ratio} |")


HEADER = ("| structure | n | dtype | bits | build s | peak GiB | bytes/prim | estimate/peak |\n"
          "|---|---:|---|---:|---:|---:|---:|---:|")


def main_huge(sizes, octree_level, big_kinds) -> int:
    rows, failed = [], False
    plan = []
    for n in sizes:
        kinds = ["points", "boxes", "triangles"] if n <= 10_000_000 else big_kinds
        for kind in kinds:
            plan.append([kind, str(n), "float32", "63"])
        if n <= 10_000_000:
            plan.append(["kdtree", str(n), "float64", "63"])
            plan.append(["octree", str(n), "float32", "63", str(octree_level)])
    print(HEADER, flush=True)
    for argv in plan:
        r = run_child(["peak", *argv, "--check"])
        rows.append(r)
        print(_row(r), flush=True)
        if "error" in r:
            failed = True
        else:
            print(f"|   | stages (ms, a cold first build): {r['stages_ms']} |", flush=True)
            for c in r["checks"]:
                print(f"|   | checks: {c} |", flush=True)
            if r["kind"] != "octree" and r["refused_growth"] > 16 << 20:
                print(f"|   | WARNING: the refused build raised the peak by {r['refused_growth'] / 2**20:.0f} MiB |")
                failed = True
    return 1 if failed else 0


def main_memory(sizes, methods) -> int:
    print(HEADER)
    bad = False
    for kind in ("points", "boxes", "triangles", "kdtree"):
        for method in (methods if kind != "kdtree" else [None]):
            for bits in ("30", "63"):
                for dt in ("float32", "float64"):
                    for n in sizes:
                        r = run_child(["peak", kind, str(n), dt, bits] + (["--method", method] if method else []))
                        print(_row(r) + (f" {method}" if method else ""), flush=True)
                        if "error" in r or not (r["peak"] <= r["estimate"] <= 1.5 * r["peak"]):
                            bad = True
                            print("|   | ESTIMATE OUT OF [peak, 1.5 x peak] |", flush=True)
    for level in ("10", "21"):
        for n in sizes[:1]:
            r = run_child(["peak", "octree", str(n), "float32", "63", level])
            print(_row(r) + f" node arrays estimated {r['estimate'] / GIB:.2f} GiB", flush=True)
    return 1 if bad else 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "peak":
        p = argparse.ArgumentParser(prog="huge.py peak")
        p.add_argument("kind", choices=["points", "boxes", "triangles", "kdtree", "octree"])
        p.add_argument("n", type=int)
        p.add_argument("dtype", choices=["float32", "float64"])
        p.add_argument("bits", type=int, choices=[30, 63])
        p.add_argument("max_level", type=int, nargs="?")
        p.add_argument("--check", action="store_true")
        p.add_argument("--method", choices=["karras", "apetrei"], help="the BVH builder's method (default: the library's)")
        a = p.parse_args(argv[1:])
        print(json.dumps(peak(a.kind, a.n, a.dtype, a.bits, a.max_level, a.check, a.method)))
        return 0
    if argv and argv[0] == "memory":
        p = argparse.ArgumentParser(prog="huge.py memory")
        p.add_argument("--sizes", default="1000000,4000000,10000000")
        p.add_argument("--methods", default="karras,apetrei", help="BVH methods to measure")
        a = p.parse_args(argv[1:])
        return main_memory([int(s) for s in a.sizes.split(",")], a.methods.split(","))
    p = argparse.ArgumentParser(prog="huge.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="10000000,50000000")
    p.add_argument("--octree-level", type=int, default=10)
    p.add_argument("--big", default="points,boxes,triangles", help="structures built at sizes above 10M")
    a = p.parse_args(argv)
    return main_huge([int(s) for s in a.sizes.split(",")], a.octree_level, a.big.split(","))


if __name__ == "__main__":
    sys.exit(main())
