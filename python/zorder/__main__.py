"""zorder's command line.

    python -m zorder bench [FILE ...] [--threads 1,2] [--bits 30|63] [--repeats 7]

builds a BVH over each mesh (the shipped Stanford Bunny by default) and prints
the paper's Table 1 breakdown — milliseconds per stage, Mprims/s — beside the
time of the sort alone on the same codes, for each thread count.

    python -m zorder render [FILE] [--out image.png] [--size 640x480] [--shade normal|depth]

builds a BVH over a mesh (the bunny by default), casts one primary ray per
pixel, writes a PNG and prints the build time and Mrays/s.
"""
from __future__ import annotations

import argparse
import platform
import sys

import numpy as np

from . import BVH, Octree, _core, io, max_threads


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _parse_threads(s: str | None) -> list[int]:
    if s is None:
        top = max_threads()
        return [1] if top == 1 else [1, top]
    try:
        out = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--threads: expected N or a list like 1,2; got {s!r}")
    if not out or min(out) < 1:
        raise SystemExit(f"--threads: thread counts must be >= 1; got {s!r}")
    return out


def _key_points(geom: io.Geometry) -> np.ndarray:
    """The points an octree is built over: the points, or the triangles' box
    centres (as the paper's Table 2, which uses the triangle centroids)."""
    if geom.points is not None:
        return geom.points
    tri = geom.vertices[geom.faces]
    half = tri.dtype.type(0.5)
    return np.ascontiguousarray(tri.min(axis=1) * half + tri.max(axis=1) * half)


def _build(geom: io.Geometry, bits: int, threads: int, tree: str = "bvh"):
    if tree == "octree":
        if geom.octree_points is None:
            geom.octree_points = _key_points(geom)
        return Octree(geom.octree_points, morton_bits=bits, threads=threads)
    # The paper's Table 1 separates build (radix tree) and boxes: the Karras
    # builder, not the default fused one (which reports boxes as 0).
    if geom.faces is not None:
        return BVH.from_triangles(geom.vertices, geom.faces, morton_bits=bits, threads=threads, method="karras")
    return BVH.from_points(geom.points, morton_bits=bits, threads=threads, method="karras")


def bench_geometry(geom: io.Geometry, bits: int, threads: list[int], repeats: int, tree: str = "bvh") -> list[dict]:
    """Best-of-`repeats` stage times (by total) per thread count, after one warm-up."""
    rows = []
    for t in threads:
        cold = _build(geom, bits, t, tree).timings["total"]  # warm-up: page in, start the thread pool
        tm = None
        for _ in range(repeats):
            # Keep only the timings: holding on to the best tree would keep its
            # memory from being reused by the next build (buffer.hpp's cache),
            # which is not how a loop that rebuilds its tree runs.
            timings = _build(geom, bits, t, tree).timings
            if tm is None or timings["total"] < tm["total"]:
                tm = dict(timings)
        # The sort alone, on the same codes in input order (the BVH's codes:
        # the octree sorts the same ones).
        bvh = _build(geom, bits, t)
        codes = np.empty_like(bvh.morton)
        codes[bvh.order] = bvh.morton
        n = len(bvh)
        del bvh
        tm["sort_alone"] = _core.time_sort(codes, bits, t, repeats)
        tm["threads"] = t
        tm["cold"] = cold
        tm["n"] = n
        rows.append(tm)
    return rows


STAGES = {
    "bvh": ("bounds", "morton", "sort", "build", "boxes", "total"),  # the paper's Table 1
    "octree": ("bounds", "morton", "sort", "dedup", "build", "convert", "total"),  # Table 2
}


def print_table(name: str, kind: str, bits: int, rows: list[dict], out=sys.stdout, tree: str = "bvh") -> None:
    n = rows[0]["n"]
    stages = STAGES[tree]
    tree_stages = ("build", "boxes") if tree == "bvh" else ("build", "convert")
    what = "BVH" if tree == "bvh" else "octree over the key points"
    print(f"\n{name}: {what}, {n:,} {kind}, {bits}-bit Morton codes", file=out)
    ratio = f"({'+'.join(tree_stages)})/sort"
    head = "threads " + "".join(f"{s:>9}" for s in stages) + f"{'Mprims/s':>10}{'sort alone':>12}{ratio:>24}{'cold total':>12}"
    print(head, file=out)
    base = rows[0]
    for r in rows:
        line = f"{r['threads']:>7} " + "".join(f"{r[s]:>9.2f}" for s in stages)
        line += f"{n / r['total'] / 1e3:>10.1f}{r['sort_alone']:>12.2f}"
        line += f"{sum(r[s] for s in tree_stages) / r['sort_alone']:>24.2f}{r['cold']:>12.2f}"
        print(line, file=out)
    if len(rows) > 1:
        last = rows[-1]
        sp = "  ".join(f"{s} {base[s] / last[s]:.2f}x" for s in stages)
        print(f"speed-up {base['threads']} -> {last['threads']} threads: {sp}", file=out)


def bench_cuda(files, bits: int, repeats: int) -> int:
    """Table 1 on the GPU (device='cuda'): GPU time per stage from CUDA events,
    beside the CPU build at every core, best of `repeats` after a warm-up."""
    from . import cuda

    if not cuda.available():
        print(f"zorder bench: device='cuda': {cuda.status()}", file=sys.stderr)
        return 2
    print(f"zorder bench — GPU {cuda.device_name()}; CPU {_cpu_name()} x {max_threads()} threads; "
          f"milliseconds, best of {repeats} after a warm-up (GPU times from CUDA events)")
    stages = STAGES["bvh"]
    for path in files:
        geom = io.load(path)

        def build(device):
            if geom.faces is not None:
                return BVH.from_triangles(geom.vertices, geom.faces, morton_bits=bits, method="karras", device=device)
            return BVH.from_points(geom.points, morton_bits=bits, method="karras", device=device)

        rows = {}
        for device in ("cuda", "cpu"):
            build(device)
            best = None
            for _ in range(repeats):
                t = build(device).timings
                if best is None or t["total"] < best["total"]:
                    best = dict(t)
            rows[device] = best
        n = len(geom)
        print(f"\n{geom.name}: BVH, {n:,} {geom.kind}, {bits}-bit Morton codes", file=sys.stdout)
        print("device " + "".join(f"{s:>9}" for s in stages) + f"{'Mprims/s':>10}")
        for device, r in rows.items():
            print(f"{device:>6} " + "".join(f"{r[s]:>9.3f}" for s in stages) + f"{n / r['total'] / 1e3:>10.1f}")
        print(f"CPU / GPU total: {rows['cpu']['total'] / rows['cuda']['total']:.1f}x")
    return 0


def cmd_bench(args) -> int:
    files = args.files or [io.shipped_mesh_path()]
    if args.device == "cuda":
        if args.tree != "bvh":
            print("zorder bench: --device cuda benchmarks the BVH (the octree has no GPU build yet)", file=sys.stderr)
            return 2
        return bench_cuda(files, args.bits, args.repeats)
    threads = _parse_threads(args.threads)
    print(f"zorder bench — {_cpu_name()}, {max_threads()} threads available; "
          f"milliseconds, best of {args.repeats} after a warm-up")
    if args.tree == "bvh":
        print("stages as in Karras 2012 Table 1: bounds (domain + validation), morton, sort, build (radix tree), boxes;")
    else:
        print("stages as in Karras 2012 Table 2: bounds, morton, sort, dedup (flag + compact), "
              "build (radix tree, counting the octree nodes per edge), convert (scan, write and link the nodes);")
    print("'cold total' is the first build of each row, before freed memory could be reused")
    for path in files:
        geom = io.load(path)
        rows = bench_geometry(geom, args.bits, threads, args.repeats, args.tree)
        print_table(geom.name, geom.kind, args.bits, rows, tree=args.tree)
    if not args.files:
        print("\n(the Stanford Bunny, courtesy of the Stanford Computer Graphics Laboratory; "
              "pass mesh files to benchmark your own)")
    return 0


def cmd_render(args) -> int:
    from . import render

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--size: expected WIDTHxHEIGHT, e.g. 640x480; got {args.size!r}")
    if w < 1 or h < 1 or w * h > 2**26:
        raise SystemExit(f"--size: width and height must be >= 1 and at most 2^26 pixels; got {args.size!r}")
    geom = io.load(args.file or io.shipped_mesh_path())
    if geom.faces is None:
        raise SystemExit(f"FILE: {geom.name} is a point cloud; render needs a triangle mesh")
    threads = None if args.threads is None else _parse_threads(args.threads)[-1]
    img, rep = render.render(geom.vertices, geom.faces, w, h, args.shade, threads)
    render.write_png(args.out, img)
    st = rep["stages"]
    print(f"zorder render — {_cpu_name()}, {threads or max_threads()} threads")
    print(f"{geom.name}: {rep['triangles']:,} triangles; BVH built in {rep['build_ms']:.2f} ms (best of 3) "
          f"(morton {st['morton']:.2f}, sort {st['sort']:.2f}, build {st['build']:.2f}, boxes {st['boxes']:.2f} ms)")
    print(f"{rep['rays']:,} primary rays ({w}x{h}) in {rep['cast_ms']:.2f} ms: {rep['mrays_per_s']:.2f} Mrays/s, "
          f"{100 * rep['hit_fraction']:.1f}% hit")
    print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m zorder", description="zorder: parallel BVH construction (Karras 2012)")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench", help="per-stage BVH build times (the paper's Table 1)")
    b.add_argument("files", nargs="*", metavar="FILE", help=".npz (vertices+faces or points), .ply, .obj; default: the shipped bunny")
    b.add_argument("--threads", default=None, help="thread count or list, e.g. 2 or 1,2 (default: 1 and all cores)")
    b.add_argument("--bits", type=int, choices=(30, 63), default=63, help="Morton code width (default 63)")
    b.add_argument("--repeats", type=int, default=7, help="builds per configuration; the best is reported (default 7)")
    b.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                   help="cpu (default) or cuda: Table 1 on the GPU beside the CPU build (docs/cuda.md)")
    b.add_argument("--tree", choices=("bvh", "octree"), default="bvh",
                   help="bvh (Table 1, default) or octree over the key points (Table 2)")
    b.set_defaults(func=cmd_bench)
    r = sub.add_parser("render", help="cast one primary ray per pixel and write a PNG")
    r.add_argument("file", nargs="?", metavar="FILE", help="a triangle mesh (.npz, .ply, .obj, ...); default: the shipped bunny")
    r.add_argument("--out", default="zorder_render.png", help="output PNG (default zorder_render.png)")
    r.add_argument("--size", default="640x480", help="WIDTHxHEIGHT in pixels (default 640x480)")
    r.add_argument("--shade", choices=("normal", "depth"), default="normal", help="shading (default normal)")
    r.add_argument("--threads", default=None, help="thread count (default: all cores)")
    r.set_defaults(func=cmd_render)
    args = p.parse_args(argv)
    if getattr(args, "repeats", 1) < 1:
        p.error("--repeats: must be >= 1")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
