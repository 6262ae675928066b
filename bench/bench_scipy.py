"""zorder.KDTree beside scipy.spatial.cKDTree, pykdtree and nanoflann, side by
side in one process per set (nanoflann through bench_kdtree_nd, the C++ tree
against nanoflann in one C++ process), and the table of docs/scipy.md's
marked section (written in place; everything else on the page is kept).

    python bench/bench_scipy.py [--rounds R] [--quick] [--no-write] [--nanoflann PATH]

Sets: the two LiDAR clouds in 3-D and their (x, y) projections, the n-body
halo (plain and in a periodic box), 1M uniform points (3-D, and 4-D, 8-D
with no target). Every query uses workers=-1 (all cores; pykdtree takes
OMP_NUM_THREADS), k = 8 with the points as queries, radii giving each point
about 16 (ball, count) or 8 (sparse matrix) neighbours; the radius queries
only for m <= 3. Per row: the best
time of each library over R rounds (libraries interleaved in each round) and
the range of the per-round ratios. Peak memory: the growth of the peak RSS
while building, in a fresh process per library, per point, with the peak
reset just before the build (see PEAK).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("ZORDER_TEST_DATA", REPO.parent / "shared" / "data"))
PAGE = REPO / "docs" / "scipy.md"
BEGIN, END = "<!-- bench_scipy:begin -->", "<!-- bench_scipy:end -->"


def sets(quick: bool):
    rng = np.random.default_rng(12)
    out = []
    for name in ("lidar_autzen_trim_110k", "lidar_aerial_france_698k"):
        f = DATA / f"{name}.npz"
        if f.is_file():
            p = np.load(f)["points"].astype(np.float64)
            p = p[: len(p) // 8] if quick else p
            out.append((f"{name} (3-D)", p, None))
            out.append((f"{name} (x, y)", np.ascontiguousarray(p[:, :2]), None))
    f = DATA / "nbody_dark_matter_halo_32k.npz"
    if f.is_file():
        h = np.load(f)["points"].astype(np.float64)
        out.append(("nbody_dark_matter_halo_32k", h, None))
        L = float(np.ptp(h, axis=0).max()) * 1.001
        out.append(("halo, periodic box", h - h.min(axis=0), L))
    n = 100_000 if quick else 1_000_000
    out.append((f"uniform {n // 1000}K (3-D)", rng.random((n, 3)), None))
    out.append((f"uniform {n // 1000}K, periodic", rng.random((n, 3)), 1.0))
    for m in (4, 8):  # a fifth of the points: kNN cost grows fast with m, for every library
        out.append((f"uniform {n // 5000}K ({m}-D)", rng.random((n // 5, m)), None))
    return out


def race(fns: dict, rounds: int) -> dict:
    """Best time (ms) of each callable, interleaved per round, and the per-round times."""
    for f in fns.values():
        f()
    per = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            per[k].append((time.perf_counter() - t) * 1e3)
    return per


def ratio_cell(per, a, b):
    """zorder's best / peer's best, and the range over rounds (per-round ratios)."""
    ra = [x / y for x, y in zip(per[a], per[b])]
    return min(per[a]) / min(per[b]), min(ra), max(ra)


# The build's peak RSS growth, per point. Not ru_maxrss before and after: the
# imports' freed heap stays resident and the peak they set stays, so a build
# that reuses it reads 0 (this table's column did, for every library). Here
# the freed heap goes back first (malloc_trim), the high-water mark is reset
# (/proc/self/clear_refs, Linux >= 4.0), and the growth is the new high-water
# mark less the resident size just before the build.
PEAK = r"""
import ctypes, sys, numpy as np
def vm(key):
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) * 1024 for l in f if l.startswith(key + ":"))
p = np.load(sys.argv[2]); box = None if sys.argv[3] == "none" else float(sys.argv[3])
lib = sys.argv[1]
if lib == "zorder":
    import zorder; make = lambda: zorder.KDTree(p, boxsize=box)
elif lib == "scipy":
    from scipy.spatial import cKDTree; make = lambda: cKDTree(p, boxsize=box)
else:
    from pykdtree.kdtree import KDTree; make = lambda: KDTree(p)
ctypes.CDLL("libc.so.6").malloc_trim(0)
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
before = vm("VmRSS")
t = make()
print((vm("VmHWM") - before) / len(p))
"""


def peak_bytes(lib, path, box) -> float | None:
    r = subprocess.run([sys.executable, "-c", PEAK, lib, path, "none" if box is None else str(box)],
                       capture_output=True, text=True)
    return float(r.stdout.strip()) if r.returncode == 0 and r.stdout.strip() else None


def nanoflann_rows(exe, p, rounds) -> dict | None:
    if not exe or not Path(exe).is_file():
        return None
    with tempfile.NamedTemporaryFile(suffix=".f64", delete=False) as f:
        np.ascontiguousarray(p, dtype=np.float64).tofile(f)
        path = f.name
    try:
        r = subprocess.run([exe, path, str(p.shape[1]), str(rounds)], capture_output=True, text=True, timeout=3600)
    finally:
        os.unlink(path)
    rows = {}
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) == 5 and not line.startswith("#"):
            rows[parts[0]] = [float(x) for x in parts[1:]]
    return rows or None


def run_set(name, p, box, rounds, nanoflann_exe):
    import zorder
    from scipy.spatial import cKDTree

    try:
        from pykdtree.kdtree import KDTree as PyKD
    except ImportError:
        PyKD = None
    res = {"set": name, "n": len(p), "m": p.shape[1], "periodic": box is not None}
    # build
    fns = {"zorder": lambda: zorder.KDTree(p, boxsize=box), "scipy": lambda: cKDTree(p, boxsize=box)}
    if PyKD is not None and box is None:
        fns["pykdtree"] = lambda: PyKD(p)
    res["build"] = race(fns, rounds)
    z, s = zorder.KDTree(p, boxsize=box), cKDTree(p, boxsize=box)
    # kNN, k = 8, the points as queries
    fns = {"zorder": lambda: z.query(p, k=8, workers=-1), "scipy": lambda: s.query(p, k=8, workers=-1)}
    if PyKD is not None and box is None:
        pk = PyKD(p)
        fns["pykdtree"] = lambda: pk.query(p, k=8)
    res["knn"] = race(fns, rounds)
    d, _ = z.query(p[:: max(1, len(p) // 4000)], k=17)
    r16 = float(np.median(d[:, -1]))
    r8 = float(np.median(d[:, 8]))
    res["r16"], res["r8"] = r16, r8
    if p.shape[1] <= 3:
        res["ball"] = race({"zorder": lambda: z.query_ball_point(p, r16, workers=-1),
                            "scipy": lambda: s.query_ball_point(p, r16, workers=-1)}, rounds)
        res["count"] = race({"zorder": lambda: z.count_neighbors(z, [r8, r16]),
                             "scipy": lambda: s.count_neighbors(s, [r8, r16])}, rounds)
        res["sparse"] = race({"zorder": lambda: z.sparse_distance_matrix(z, r8, output_type="coo_matrix"),
                              "scipy": lambda: s.sparse_distance_matrix(s, r8, output_type="coo_matrix")}, rounds)
    with tempfile.NamedTemporaryFile(suffix=".npy", delete=False) as f:
        np.save(f, p)
        path = f.name
    try:
        res["peak"] = {lib: peak_bytes(lib, path, box) for lib in ("zorder", "scipy") + (("pykdtree",) if
                                                                                            box is None else ())}
    finally:
        os.unlink(path)
    if box is None:
        res["nanoflann"] = nanoflann_rows(nanoflann_exe, p, rounds)
    return res


def machine() -> str:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from suite import machine as suite_machine  # lscpu's model name, as the suite reports it

    m = suite_machine()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{m['model']}, {m['cores']} cores, load average {load:.1f} at the start"


def fmt_ratio(c):
    best, lo, hi = c
    return f"**{best:.2f}** ({lo:.2f}–{hi:.2f})"


def render(results, meta) -> str:
    import scipy

    L = [BEGIN, "<!-- written by bench/bench_scipy.py: edits between the markers are overwritten -->", "",
         f"Measured {meta['date']} on {meta['machine']} (shared with other jobs: times are noisy, so each "
         f"ratio is the best time's and, in parentheses, the range of the {meta['rounds']} rounds' ratios); "
         f"zorder {meta['zorder']}, scipy {scipy.__version__}, pykdtree {meta['pykdtree']}, nanoflann from "
         "Debian's libnanoflann-dev. Time ratios are zorder / peer: below 1, zorder is faster. Queries use "
         "every core (workers=-1; scipy's count_neighbors and sparse_distance_matrix have no workers and run "
         "on one).", "",
         "| set | n, m | build / pykdtree | build / scipy | kNN k=8 / scipy | kNN / pykdtree | "
         "ball / scipy | count / scipy | sparse / scipy | peak B/pt zorder, scipy, pykdtree |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        def cell(key, peer):
            per = r.get(key)
            if not per or peer not in per:
                return "—"
            return fmt_ratio(ratio_cell(per, "zorder", peer))
        pk = r.get("peak", {})
        peak = ", ".join("—" if pk.get(k) is None else f"{pk[k]:.0f}" for k in ("zorder", "scipy", "pykdtree")
                         if k in pk)
        L.append(f"| {r['set']} | {r['n']:,}, {r['m']} | {cell('build', 'pykdtree')} | {cell('build', 'scipy')} | "
                 f"{cell('knn', 'scipy')} | {cell('knn', 'pykdtree')} | {cell('ball', 'scipy')} | "
                 f"{cell('count', 'scipy')} | {cell('sparse', 'scipy')} | {peak} |")
    L += ["", "The C++ tree (the same code zorder.KDTree runs) beside nanoflann in one C++ process "
          "(bench/bench_kdtree_nd.cpp), k = 8, the points as queries, all cores; throughput ratio = "
          "nanoflann's kNN time / zorder's (above 1, zorder is faster), best of the rounds:", "",
          "| set | zorder build ms | nanoflann build ms (leaf 10) | zorder kNN ms | nanoflann kNN ms (leaf 10, 16) | "
          "kNN throughput / nanoflann |", "|---|---|---|---|---|---|"]
    for r in results:
        nf = r.get("nanoflann")
        if not nf or "zorder" not in nf:
            continue
        z, a, b = nf["zorder"], nf.get("nanoflann-leaf10"), nf.get("nanoflann-leaf16")
        fastest = min(x[2] for x in (a, b) if x)
        L.append(f"| {r['set']} | {z[0]:.1f} | {a[0]:.1f} | {z[2]:.1f} | {a[2]:.1f}, {b[2]:.1f} | "
                 f"**{fastest / z[2]:.2f}** |")
    L += ["", END]
    return "\n".join(L)


def write_page(block: str) -> None:
    text = PAGE.read_text(encoding="utf-8")
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        text = head + block + tail
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    PAGE.write_text(text, encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="1/8 of the LiDAR sets, 100K uniform points")
    ap.add_argument("--no-write", action="store_true", help="print the table, leave docs/scipy.md alone")
    ap.add_argument("--nanoflann", default=str(REPO / "build" / "bench" / "bench" / "bench_kdtree_nd"),
                    help="the bench_kdtree_nd executable (built by CMake with the benchmarks)")
    ap.add_argument("--json", help="also write the raw times here")
    args = ap.parse_args(argv)
    import zorder

    try:
        import pykdtree
        pkv = getattr(pykdtree, "__version__", "installed")
    except ImportError:
        pkv = "not installed"
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": machine(), "rounds": args.rounds,
            "zorder": zorder.__version__, "pykdtree": pkv}
    results = []
    for name, p, box in sets(args.quick):
        print(f"{name}: {len(p):,} x {p.shape[1]}", flush=True)
        results.append(run_set(name, p, box, args.rounds, args.nanoflann))
    block = render(results, meta)
    print(block)
    if args.json:
        Path(args.json).write_text(json.dumps({"meta": meta, "results": results}, indent=1))
    if not args.no_write:
        write_page(block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
