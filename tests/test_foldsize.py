import numpy as np
import pytest

from foldsmooth_addon.core.foldsize import iterations_to_keep, kept_fraction
from foldsmooth_addon.core.smoothing import SmoothSettings, smooth
from foldsmooth_addon.core.topology import Topology
from meshes import grid


def _triangle_lattice(nx, ny, h):
    """Equilateral triangles of edge h: rows h√3/2 apart, every other row shifted by h/2."""
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)) * h, j * h * np.sqrt(3) / 2, 0 * i], -1).reshape(-1, 3).astype(np.float64)
    v = lambda a, b: (b * nx + a).ravel()  # noqa: E731
    tris = []
    for jj in range(ny - 1):
        a = np.arange(nx - 1)
        if jj % 2 == 0:
            tris += [np.stack([v(a, jj), v(a + 1, jj), v(a, jj + 1)], 1), np.stack([v(a + 1, jj), v(a + 1, jj + 1), v(a, jj + 1)], 1)]
        else:
            tris += [np.stack([v(a, jj), v(a + 1, jj), v(a + 1, jj + 1)], 1), np.stack([v(a, jj), v(a + 1, jj + 1), v(a, jj + 1)], 1)]
    return pos, np.concatenate(tris)


def _wave_sheet(width_edges, triangles, h=0.01):
    """A wave of wavelength ``width_edges`` edges along x, on a quad grid or a triangle lattice."""
    n = 8 * width_edges + 1
    if triangles:
        pos, tris = _triangle_lattice(n, 37, h)
        topo = Topology.from_triangles(len(pos), tris)
    else:
        pos, fs, fz, cv = grid(n, 33, size=h * (n - 1))
        topo = Topology.from_polygons(len(pos), fs, fz, cv)
    pos[:, 2] = 0.1 * h * np.sin(2 * np.pi * pos[:, 0] / (width_edges * h))
    y0, y1 = pos[:, 1].min(), pos[:, 1].max()
    inner = ((pos[:, 0] > 2 * width_edges * h) & (pos[:, 0] < 6 * width_edges * h)
             & (pos[:, 1] > y0 + 0.1 * (y1 - y0)) & (pos[:, 1] < y1 - 0.1 * (y1 - y0)))
    return pos.astype(np.float32), topo, inner, h


def _lattice_gain(width_edges, lam, triangles):
    """One uniform step's exact gain on a wave along x: 1 - λ (1 - neighbour mean of cos(k Δx))."""
    kh = 2 * np.pi / width_edges
    mean_cos = (2 * np.cos(kh) + 4 * np.cos(kh / 2)) / 6 if triangles else (np.cos(kh) + 1) / 2
    return 1 - lam * (1 - mean_cos)


@pytest.mark.parametrize("triangles", [False, True], ids=["quads", "triangles"])
@pytest.mark.parametrize("width_edges", [6, 12])
@pytest.mark.parametrize("lam", [0.5, 0.8])
def test_kept_fraction_matches_measured_attenuation(width_edges, lam, triangles):
    pos, topo, inner, h = _wave_sheet(width_edges, triangles)
    assert abs(topo.mean_edge_length(pos) - h) < 5e-3 * h  # the wave lengthens edges by 0.1 %
    n = iterations_to_keep(width_edges * h, h, 0.3, lam)
    out = smooth(topo, pos, SmoothSettings("LAPLACIAN", n, lam, boundary="FREE"))
    measured = np.ptp(out[inner, 2]) / np.ptp(pos[inner, 2])
    predicted = kept_fraction(width_edges * h, h, n, lam)
    assert abs(predicted - 0.3) < 0.05  # rounding of n
    exact = _lattice_gain(width_edges, lam, triangles) ** n  # the lattice's own gain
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
