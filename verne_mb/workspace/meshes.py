"""Workspace surfaces: marching cubes over the task-space voxel occupancy, as STL.

Lengths in mm (the paper's frame, z down), as in every file verne_mb writes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.ndimage import gaussian_filter
from skimage.measure import marching_cubes

from verne_mb import files
from verne_mb.workspace.volumes import Occupancy

#: Gaussian smoothing (in voxels) of the occupancy before marching cubes.
#: Measured on the nominal workspace (8 mm voxels): unsmoothed, the binary
#: grid's ambiguous cubes left slivers and an open surface; 0.8 gives one
#: closed surface of sphere topology whose volume is 0.2% below the voxels'.
SMOOTHING = 0.8


def surface(occ: Occupancy, smoothing: float = SMOOTHING) -> trimesh.Trimesh:
    """A closed triangle mesh of the occupied voxels' boundary (mm).

    Marching cubes at level 0.5 over the occupancy grid padded by one empty
    voxel on every side (so every surface closes) and smoothed by a Gaussian
    of ``smoothing`` voxels.

    Args:
        occ: the voxel occupancy (mm, machine frame).
        smoothing: Gaussian width, voxels (0: none).

    Returns:
        The mesh, vertices in mm; empty if no voxel is occupied.
    """
    if not occ.grid.any():
        return trimesh.Trimesh()
    padded = np.pad(occ.grid.astype(np.float32), 1)
    if smoothing > 0:
        padded = gaussian_filter(padded, smoothing)
    verts, faces, _, _ = marching_cubes(padded, level=0.5, spacing=(occ.voxel_mm,) * 3)
    verts += occ.origin_mm - occ.voxel_mm  # the padding shifted index 0 by one voxel
    mesh = trimesh.Trimesh(verts, faces, process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def write_stl(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write ``mesh`` as a binary STL (mm) atomically, creating its directory; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return files.write_bytes(path, mesh.export(file_type="stl"))
