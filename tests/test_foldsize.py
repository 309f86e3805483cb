import numpy as np
import pytest

from foldsmooth_addon.core.foldsize import iterations_to_keep, kept_fraction
from foldsmooth_addon.core.smoothing import SmoothSettings, smooth
from foldsmooth_addon.core.topology import Topology
from meshes import grid, triangulate_quads


def _wave_sheet(width_edges, triangles, h=0.01):
    n = 8 * width_edges + 1
    pos, fs, fz, cv = grid(n, 33, size=h * (n - 1), z=lambda x, y: 0.1 * h * np.sin(2 * np.pi * x / (width_edges * h)))
    topo = Topology.from_triangles(len(pos), triangulate_quads(fs, fz, cv)) if triangles else Topology.from_polygons(len(pos), fs, fz, cv)
    inner = (pos[:, 0] > 2 * width_edges * h) & (pos[:, 0] < 6 * width_edges * h) & (pos[:, 1] > 0.1 * h * 32) & (pos[:, 1] < 0.9 * h * 32)
    return pos, topo, inner, h


@pytest.mark.parametrize("width_edges", [6, 12])
@pytest.mark.parametrize("lam", [0.5, 0.8])
def test_kept_fraction_matches_measured_attenuation_on_a_quad_grid(width_edges, lam):
    pos, topo, inner, h = _wave_sheet(width_edges, triangles=False)
    n = iterations_to_keep(width_edges * h, h, 0.3, lam)
    out = smooth(topo, pos, SmoothSettings("LAPLACIAN", n, lam, boundary="FREE"))
    measured = np.ptp(out[inner, 2]) / np.ptp(pos[inner, 2])
    predicted = kept_fraction(width_edges * h, h, n, lam)
    assert abs(predicted - 0.3) < 0.05  # rounding of n
    exact = (1 - lam * (1 - np.cos(2 * np.pi / width_edges)) / 2) ** n  # the lattice's own gain
    assert abs(measured - exact) < 0.01
    assert abs(measured - predicted) / predicted < 0.2


def test_one_fold_width_means_the_same_at_two_resolutions():
    coarse = _wave_sheet(8, triangles=False, h=0.02)
    fine = _wave_sheet(16, triangles=False, h=0.01)  # the same 16 cm fold, edges half as long
    kept = []
    for pos, topo, inner, h in (coarse, fine):
        n = iterations_to_keep(0.16, h, 0.25, 0.5)
        out = smooth(topo, pos, SmoothSettings("LAPLACIAN", n, 0.5, boundary="FREE"))
        kept.append(np.ptp(out[inner, 2]) / np.ptp(pos[inner, 2]))
    assert abs(kept[0] - kept[1]) < 0.05 and abs(kept[0] - 0.25) < 0.07


def test_bad_arguments():
    with pytest.raises(ValueError):
        iterations_to_keep(0, 1, 0.5, 0.5)
    with pytest.raises(ValueError):
        iterations_to_keep(1, 1, 1.5, 0.5)
