#!/usr/bin/env python3
"""Plots of bench_paper's JSON (the paper's Figures 1 and 5, on our CPU).

    python3 bench/plot_paper.py build/base/paper.json docs/plots

Writes, per mesh and code width:
  paper_threads_<mesh>_<bits>.png    time per stage vs real threads (best of N,
                                     median as a thin bar), ours beside the baselines;
  paper_simcores_<mesh>_<bits>.png   the simulated-N-cores curves (section 5):
                                     Mprims/s vs N for the hierarchy (Figure 1 style)
                                     and ms per stage vs N (Figure 5 style, stacked, bare);
                                     the Mprims/s panel also shows each curve with the
                                     measured fork/join cost charged once per kernel.
Needs matplotlib (not a dependency of zorder; pip install matplotlib in a venv).
"""
import json
import os
import sys

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # guard: the benchmark itself does not need it
    plt = None

LABEL = {
    "karras_radix": "ours: radix tree (Karras)",
    "garanzha_hierarchy": "Garanzha 2011: hierarchy, level by level",
    "garanzha_hierarchy_atomic_per_node": "Garanzha, one atomic per node",
    "karras_boxes": "ours: boxes bottom-up (atomic counters)",
    "garanzha_boxes_level_by_level": "Garanzha: boxes level by level",
    "octree_radix_conv": "ours: octree radix + conv",
    "zhou_levels": "Zhou 2011: levels",
    "zhou_levels_assemble": "Zhou 2011: levels + assemble",
}


def main(argv):
    if len(argv) < 2:
        print(__doc__)
        return 2
    src = argv[1]
    out = argv[2] if len(argv) > 2 else "docs/plots"
    if plt is None:
        print("plot_paper.py: matplotlib is not installed; no plots written", file=sys.stderr)
        return 0
    with open(src) as f:
        data = json.load(f)
    launch = data.get("launch_ms", 0.0)
    machine = "%s, %d threads" % (data.get("machine", "?"), data.get("threads_available", 0))
    os.makedirs(out, exist_ok=True)
    rows = data["rows"]
    groups = sorted({(r["mesh"], r["bits"], r["n"]) for r in rows})
    written = []
    for mesh, bits, n in groups:
        mine = [r for r in rows if r["mesh"] == mesh and r["bits"] == bits]
        thr = [r for r in mine if r["kind"] == "threads"]
        sim = [r for r in mine if r["kind"] == "simulated"]
        title = "%s (%d triangles, %d-bit codes)" % (mesh, n, bits)

        if thr:
            stages = [s for s in LABEL if any(r["stage"] == s for r in thr)]
            threads = sorted({r["threads"] for r in thr})
            fig, ax = plt.subplots(figsize=(10, 5))
            width = 0.8 / len(threads)
            for k, t in enumerate(threads):
                best = [next(r["best_ms"] for r in thr if r["stage"] == s and r["threads"] == t) for s in stages]
                med = [next(r["median_ms"] for r in thr if r["stage"] == s and r["threads"] == t) for s in stages]
                xs = [i + (k - (len(threads) - 1) / 2) * width for i in range(len(stages))]
                ax.bar(xs, best, width, label="%d thread%s (best)" % (t, "" if t == 1 else "s"))
                ax.scatter(xs, med, color="k", marker="_", s=80, zorder=3, label="median" if k == 0 else None)
            ax.set_xticks(range(len(stages)))
            ax.set_xticklabels([LABEL[s] for s in stages], rotation=25, ha="right", fontsize=8)
            ax.set_ylabel("ms")
            ax.set_title("Time per stage vs threads: " + title + "\n" + machine, fontsize=9)
            ax.legend(fontsize=8)
            fig.tight_layout()
            p = os.path.join(out, "paper_threads_%s_%d.png" % (mesh, bits))
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)

        if sim:
            cores = sorted({r["cores"] for r in sim})

            def series(stage, with_launch=False):
                v = []
                for c in cores:
                    r = next(r for r in sim if r["stage"] == stage and r["cores"] == c)
                    v.append(r["ms"] + (launch * r["kernels"] if with_launch else 0.0))
                return v

            fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
            ax = axes[0]  # Figure 1: hierarchy generation, Mprims/s vs N
            for stage, style in (("karras_radix", "g--o"), ("garanzha_hierarchy", "r-s")):
                ax.plot(cores, [n / 1e3 / ms for ms in series(stage)], style, label=LABEL[stage])
                ax.plot(cores, [n / 1e3 / ms for ms in series(stage, True)], style, alpha=0.35,
                        label=LABEL[stage] + " + launch")
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.set_xlabel("simulated cores N")
            ax.set_ylabel("Mprims/s (hierarchy generation)")
            ax.set_title("Figure 1 style", fontsize=9)
            ax.legend(fontsize=7)
            for ax, parts, name in (
                (axes[1], ("karras_radix", "karras_boxes"), "ours (Karras)"),
                (axes[2], ("garanzha_hierarchy", "garanzha_boxes_level_by_level"), "Garanzha 2011"),
            ):  # Figure 5: time per stage vs N
                bottom = [0.0] * len(cores)
                for stage in parts:
                    v = series(stage)
                    ax.bar([str(c) for c in cores], v, bottom=bottom, label=LABEL[stage])
                    bottom = [a + b for a, b in zip(bottom, v)]
                ax.set_xlabel("simulated cores N")
                ax.set_ylabel("ms")
                ax.set_title("Figure 5 style: %s" % name, fontsize=9)
                ax.legend(fontsize=7)
            fig.suptitle("Simulated N cores (longest of N groups per kernel, summed): %s\n%s; launch = %.4f ms "
                         "(fork/join of one 2-thread pass, measured)" % (title, machine, launch), fontsize=9)
            fig.tight_layout()
            p = os.path.join(out, "paper_simcores_%s_%d.png" % (mesh, bits))
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)

            # octree: ours vs Zhou
            fig, ax = plt.subplots(figsize=(6, 4.4))
            for stage, style in (("octree_radix_conv", "g--o"), ("zhou_levels_assemble", "r-s")):
                ax.plot(cores, series(stage), style, label=LABEL[stage])
                ax.plot(cores, series(stage, True), style, alpha=0.35, label=LABEL[stage] + " + launch")
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.set_xlabel("simulated cores N")
            ax.set_ylabel("ms")
            ax.set_title("Octree, simulated cores: %s\n%s" % (title, machine), fontsize=8)
            ax.legend(fontsize=7)
            fig.tight_layout()
            p = os.path.join(out, "paper_simcores_octree_%s_%d.png" % (mesh, bits))
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)
    for p in written:
        print("wrote", p)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
