"""Synthetic cloth sheets with folds of known width and amplitude (lengths in edge lengths h)."""

import numpy as np

from foldsmooth_addon.core.topology import Topology
from meshes import grid


def ridge(x, start, width, height):
    """One fold: a raised cosine ridge of the given width (trough to trough) starting at ``start``."""
    u = (x - start) / width
    return np.where((u >= 0) & (u <= 1), height * 0.5 * (1 - np.cos(2 * np.pi * u)), 0.0)


def sheet(nx, ny, h, height_fn):
    pos, fs, fz, cv = grid(nx, ny, size=h * (nx - 1), z=height_fn)
    return pos.astype(np.float32), Topology.from_polygons(len(pos), fs, fz, cv)


def three_region_sheet(h=1.0, subdivide=1):
    """Flat | one big fold (12 h wide, 4 h tall) | wrinkles (4 h wide, 0.4 h tall), along x."""
    hs = h / subdivide

    def z(x, y):
        big = ridge(x, 50 * h, 12 * h, 4 * h)
        wr = np.where((x >= 90 * h) & (x <= 130 * h), 0.2 * h * np.sin(2 * np.pi * (x - 90 * h) / (4 * h)), 0.0)
        return big + wr

    nx = 150 * subdivide + 1
    ny = 40 * subdivide + 1
    pos, topo = sheet(nx, ny, hs, z)
    regions = {
        "flat": (pos[:, 0] < 35 * h),
        "big": (pos[:, 0] >= 46 * h) & (pos[:, 0] <= 66 * h),
        "wrinkles": (pos[:, 0] >= 92 * h) & (pos[:, 0] <= 128 * h),
    }
    interior = (pos[:, 1] > 4 * h) & (pos[:, 1] < (ny - 1) * hs - 4 * h)
    return pos, topo, {k: v & interior for k, v in regions.items()}


def amplitude(z, region):
    return float(z[region].max() - z[region].min())
