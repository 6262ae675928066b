"""The domain= argument of the builders (a given Morton cube): the tree's own
cube given back builds the same bytes; codes in another cube follow the
quantisation contract with clamping outside it; queries stay exact; bad
domains are refused naming the argument; zorder.distributed without MPI is a
clear ImportError."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from reference import interleave

import zorder


def given_cube_codes(p: np.ndarray, lo: np.ndarray, side: float, bits: int = 63) -> np.ndarray:
    """The contract's codes in the cube [lo, lo + side]^3: q = floor((c - lo) / side * 2^b), clamped per axis
    to [0, 2^b - 1] (points: the key point is the point)."""
    b = {30: 10, 63: 21}[bits]
    with np.errstate(all="ignore"):
        t = np.floor((p - lo) / side * 2.0**b)
    return interleave(np.clip(np.nan_to_num(t, nan=0.0), 0, 2**b - 1), bits)


def test_own_domain_gives_the_same_tree():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(3000, 3)).astype(np.float32)
    a = zorder.BVH.from_points(p)
    b = zorder.BVH.from_points(p, domain=a.morton_domain)
    for name in ("children", "parent", "order", "morton", "lower", "upper"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    ka = zorder.KDTree(p, morton_bits=30)
    kb = zorder.KDTree(p, morton_bits=30, domain=ka.morton_domain)
    assert ka.split_value.tobytes() == kb.split_value.tobytes()


@pytest.mark.parametrize("side", [8.0, 0.5])
def test_codes_in_a_given_cube_clamp_outside_it(side):
    rng = np.random.default_rng(2)
    p = rng.uniform(-1, 1, size=(2000, 3))
    lo = np.array([-0.25, -2.0, -0.1])
    t = zorder.BVH.from_points(p, domain=(lo, side))
    got_lo, got_side = t.morton_domain
    assert np.array_equal(got_lo, lo) and got_side == side
    # The independent reference, with the per-axis clamp of the contract.
    want = given_cube_codes(p, lo, side)
    assert np.array_equal(t.morton, want[t.order])


def test_queries_stay_exact_outside_the_cube():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    p = rng.normal(size=(4000, 3))
    q = rng.normal(size=(100, 3)) * 1.5
    t = zorder.KDTree(p, domain=(np.zeros(3), 0.01))  # nearly every point outside
    d, i = t.query(q, k=5)
    d0, i0 = cKDTree(p).query(q, k=5)
    assert np.array_equal(i, i0) and np.allclose(d, d0)
    want = cKDTree(p).query_pairs(0.05, output_type="ndarray")
    assert want.shape[0] > 50
    assert np.array_equal(t.query_pairs(0.05, output_type="ndarray"), want[np.lexsort((want[:, 1], want[:, 0]))])
    b = zorder.BVH.from_boxes(p, p + 0.05, domain=((0, 0, 0), 0.0))
    assert np.array_equal(b.overlap_pairs(), zorder.BVH.from_boxes(p, p + 0.05).overlap_pairs())


@pytest.mark.parametrize(
    "domain, exc, text",
    [
        ((np.zeros(2), 1.0), ValueError, "domain: the lower corner must have shape (3,)"),
        (((0, np.nan, 0), 1.0), ValueError, "domain: the lower corner must be finite"),
        (((0, 0, 0), -1.0), ValueError, "domain: side must be finite and >= 0"),
        (((0, 0, 0), np.inf), ValueError, "domain: side must be finite and >= 0"),
        ((0, 0, 0), TypeError, "domain: expected None or (lower corner (3,), side)"),
        (((0, 0, 1e300), 1.0), ValueError, "domain: lower corner"),  # not finite as float32
    ],
)
def test_bad_domains_are_refused(domain, exc, text):
    p = np.zeros((10, 3), dtype=np.float32)
    with pytest.raises(exc, match=None) as e:
        zorder.BVH.from_points(p, domain=domain)
    assert str(e.value).startswith(text), str(e.value)


def test_input_is_still_validated_under_a_given_domain():
    p = np.zeros((10, 3))
    p[4, 2] = np.nan
    with pytest.raises(ValueError, match="data: must be finite"):
        zorder.KDTree(p, domain=((0, 0, 0), 1.0))


def test_distributed_without_mpi4py_is_a_clear_import_error():
    code = "import sys; sys.modules['mpi4py'] = None\ntry:\n import zorder.distributed\nexcept ImportError as e:\n print(e)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert "zorder.distributed needs MPI and mpi4py" in out and "pip install" in out, out


def test_distributed_without_its_extension_says_how_to_build_it():
    # A plain `pip install .` leaves zorder._mpi out (pyproject.toml); the error names the switch.
    code = "import sys; sys.modules['zorder._mpi'] = None\ntry:\n import zorder.distributed\nexcept ImportError as e:\n print(e)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    if "mpi4py is not importable" in out:
        pytest.skip("no mpi4py here: the import fails before it looks for zorder._mpi")
    assert "zorder.distributed needs MPI and mpi4py" in out and "-C cmake.define.ZORDER_MPI=ON" in out, out
