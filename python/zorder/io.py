"""Reading the inputs of the benchmark CLI: meshes and point clouds.

- ``.npz`` with ``vertices`` (V, 3) and ``faces`` (F, 3): a triangle mesh;
  with ``points`` (N, 3): a point cloud (the format of the project's data set);
- ``.ply``, ``.obj``, ``.stl``, ``.off``: a triangle mesh read by trimesh.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources

import numpy as np

SHIPPED_MESH = "stanford_bunny_69k.npz"


@dataclass
class Geometry:
    name: str
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    points: np.ndarray | None = None
    octree_points: np.ndarray | None = None  # cached key points for --tree octree

    @property
    def size(self) -> int:
        return len(self.faces) if self.faces is not None else len(self.points)

    @property
    def kind(self) -> str:
        return "triangles" if self.faces is not None else "points"


def shipped_mesh_path() -> str:
    """Path of the Stanford Bunny shipped with the package (see data/CREDITS.md)."""
    return str(resources.files("zorder").joinpath("data", SHIPPED_MESH))


def load(path: str) -> Geometry:
    name = os.path.basename(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.exists(path):
        raise FileNotFoundError(f"FILE: no such file: {path}")
    if ext == ".npz":
        with np.load(path, allow_pickle=False) as d:
            if "vertices" in d and "faces" in d:
                return Geometry(name, vertices=d["vertices"], faces=d["faces"])
            if "points" in d:
                return Geometry(name, points=d["points"])
        raise ValueError(f"FILE: {path} holds neither 'vertices'+'faces' nor 'points'")
    if ext in (".ply", ".obj", ".stl", ".off"):
        import trimesh

        mesh = trimesh.load(path, force="mesh", process=False)
        return Geometry(name, vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces))
    raise ValueError(f"FILE: unsupported extension {ext!r} (expected .npz, .ply, .obj, .stl or .off)")
