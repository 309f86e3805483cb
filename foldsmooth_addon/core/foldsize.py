"""How many smoothing iterations flatten a fold of a given width: one length means the same
on coarse and fine meshes.

A fold of width L (trough to trough, i.e. one wavelength) on a mesh of edge length h is a wave of
wavenumber k = 2π/L. One uniform Laplacian step with step λ multiplies its amplitude by the
neighbour average of cos(k h cos θ), which for a quad or triangle lattice (the directions' mean
of cos² θ is 1/2) is ``g = 1 - λ (1 - cos kh) / 2 ≈ 1 - λ π² h² / L²``. After N steps the fold
keeps ``exp(-N λ π² h² / L²)`` of its amplitude, so keeping a fraction r takes

    N = ln(1/r) · (L / (π h))² / λ

iterations: the (L/(πh))² of the folklore rule, for r = 1/e and λ = 1. ``tests/test_foldsize.py``
measures it on meshes.
"""

from __future__ import annotations

import math


def kept_fraction(width: float, edge_length: float, iterations: int, lam: float) -> float:
    """Predicted fraction of a fold's amplitude left after uniform Laplacian smoothing."""
    return math.exp(-iterations * lam * (math.pi * edge_length / width) ** 2)


def iterations_to_keep(width: float, edge_length: float, fraction: float, lam: float) -> int:
    """Uniform Laplacian iterations that leave ``fraction`` of a fold of ``width`` (at least 1)."""
    if width <= 0 or edge_length <= 0:
        raise ValueError("fold width and edge length must be positive")
    if not 0.0 < fraction < 1.0:
        raise ValueError("kept fraction must be between 0 and 1")
    n = math.log(1.0 / fraction) * (width / (math.pi * edge_length)) ** 2 / lam
    return max(1, round(n))
