"""Huge inputs (slow; skipped unless ZORDER_HUGE is set): scripts/huge.py builds
10M-primitive BVHs (points, boxes, triangles), a k-d tree and an octree, each in
a fresh interpreter, spot-checks them against the contract and measures their
peak memory against the refusal estimate.

    ZORDER_HUGE=1 python -m pytest tests/python/test_huge.py          # 10M
    ZORDER_HUGE=10000000,50000000 python -m pytest tests/python/test_huge.py
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HUGE = Path(__file__).resolve().parents[2] / "scripts" / "huge.py"
SIZES = os.environ.get("ZORDER_HUGE", "")


@pytest.mark.skipif(not SIZES, reason="slow: set ZORDER_HUGE=1 (10M) or a list of sizes to run")
def test_huge_builds_spot_checked():
    sizes = "10000000" if SIZES == "1" else SIZES
    r = subprocess.run([sys.executable, str(HUGE), "--sizes", sizes], capture_output=True, text=True, timeout=7200)
    print(r.stdout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "FAILED" not in r.stdout and "checks:" in r.stdout
