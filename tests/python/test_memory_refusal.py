"""Memory refusal (include/zorder/detail/memory.hpp) from Python: every builder
refuses, with a ValueError naming the argument, when the memory it would need
exceeds what is available (here set by ZORDER_MEMORY_LIMIT_BYTES), before it
allocates; and the estimate it refuses against covers the real peak of a build
without exceeding it by more than 1.5x (measured by scripts/huge.py in a fresh
interpreter: high-water RSS during the build minus RSS before it)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import zorder

HUGE = Path(__file__).resolve().parents[2] / "scripts" / "huge.py"
P = np.random.default_rng(3).random((1000, 3))


@pytest.mark.parametrize("build, prefix", [
    (lambda: zorder.BVH.from_points(P), "primitives: building a BVH over 1000 primitives needs about "),
    (lambda: zorder.BVH.from_boxes(P, P + 1), "primitives: building a BVH over 1000 primitives needs about "),
    (lambda: zorder.BVH.from_triangles(P, np.arange(30).reshape(10, 3)),
     "primitives: building a BVH over 10 primitives needs about "),
    (lambda: zorder.KDTree(P), "points: building a k-d tree over 1000 points needs about "),
    (lambda: zorder.Octree(P), "points: building the nodes of an octree over 1000 points needs about "),
], ids=["points", "boxes", "triangles", "kdtree", "octree"])
def test_refused_when_memory_is_short(monkeypatch, build, prefix):
    monkeypatch.setenv("ZORDER_MEMORY_LIMIT_BYTES", "65536")
    with pytest.raises(ValueError) as info:
        build()
    msg = str(info.value)
    assert msg.startswith(prefix) and "GiB, only 6.1e-05 GiB available" in msg, msg
    monkeypatch.setenv("ZORDER_MEMORY_LIMIT_BYTES", str(1 << 40))
    build()  # enough: builds
    monkeypatch.delenv("ZORDER_MEMORY_LIMIT_BYTES")
    build()  # the machine's own figure: builds


@pytest.mark.parametrize("kind, dtype, bits, method", [
    ("points", "float32", 30, None), ("points", "float64", 63, None), ("boxes", "float32", 63, None),
    ("triangles", "float64", 30, None), ("triangles", "float64", 63, "karras"), ("kdtree", "float32", 63, None),
    ("kdtree", "float32", 30, None), ("kdtree", "float64", 30, None),
    ("points", "float32", 30, "apetrei"), ("boxes", "float64", 30, "apetrei"),
])
def test_estimate_covers_measured_peak(kind, dtype, bits, method):
    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("needs Linux /proc to measure peak RSS")
    n = 1_000_000
    extra = [] if method is None else ["--method", method]
    r = subprocess.run([sys.executable, str(HUGE), "peak", kind, str(n), dtype, str(bits), *extra],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["estimate"] is not None, "the build was not refused under ZORDER_MEMORY_LIMIT_BYTES=1"
    assert m["peak"] <= m["estimate"] <= 1.5 * m["peak"], m
    assert m["refused_growth"] < 8 << 20, f"a refused build allocated {m['refused_growth']} bytes"
