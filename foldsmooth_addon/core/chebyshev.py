"""Chebyshev acceleration of blended Laplacian smoothing: N iterations' worth in fewer steps.

One blended step ``G(x) = P_o + w (S_λ(x) - P_o)`` is affine, ``G(x) = M x + c``, and on any
mesh and weights in [0, 1] the eigenvalues of M are real and lie in ``[t_min, 1]`` with
``t_min = min(0, 1 - 2λ)`` (M is a diagonal matrix in [0, 1] times a matrix similar to a
symmetric one with eigenvalues in [1 - 2λ, 1]). N plain steps leave each eigen-component
multiplied by ``t^N``. K steps of Chebyshev's semi-iteration, written with the last move d,

    d_k = ρ_{k+1} γ (G(x_k) - x_k) + (ρ_{k+1} - 1) d_{k-1},    x_{k+1} = x_k + d_k    (ρ_1 = 1),

multiply it by ``q(t) = T_K(z(t)) / T_K(z(1))`` instead, with ``z`` mapping a band
``[t_min, β]`` onto [-1, 1]: q is at most ``1 / T_K(z(1))`` in size on the band and rises to
q(1) = 1 above it. Each step is an affine combination, so a vertex with w = 0 keeps P_o and a
flat mesh stays flat; a change made to x between steps (a collision push) is kept as it is, not
carried on by d. A sliding boundary's rows read only boundary neighbours, which keeps M
block-triangular with real eigenvalues; its projection back onto the input boundary follows
every step.

:func:`plan` picks the smallest K and its band for which q matches t^N within ``TOLERANCE``
wherever t^N is at least ``RIPPLE`` (the folds that N iterations keep in part keep the same
fraction) and stays within ±``RIPPLE`` elsewhere (the folds N iterations remove keep at most
that). The step count grows about as √N: 54 iterations take 15 steps.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Largest |q| where N plain iterations keep less than this fraction (their folds are removed).
RIPPLE = 0.05
#: Largest |q(t) - t^N| where N plain iterations keep at least RIPPLE.
TOLERANCE = 0.03
#: A Chebyshev step costs about this many plain steps (its two extra vector updates; measured
#: 1.2-1.4 on 100k-vertex cloth): fewer steps than N / STEP_COST are needed for a gain.
STEP_COST = 1.4
_SAMPLES = 512
_BANDS = 256


def _ratios(sigma: float, steps: int) -> list[float]:
    """ρ_2 … ρ_K of the recurrence (ρ_1 = 2 starts it; the first step uses 1)."""
    rho, out = 2.0, []
    for _ in range(steps - 1):
        rho = 1.0 / (1.0 - rho / (4.0 * sigma * sigma))
        out.append(rho)
    return out


def response(t, steps: int, beta: float, t_min: float) -> np.ndarray:
    """q(t) of ``steps`` Chebyshev steps on the band [t_min, beta], by the recurrence itself."""
    t = np.asarray(t, dtype=np.float64)
    gamma = 2.0 / (2.0 - t_min - beta)
    sigma = (2.0 - t_min - beta) / (beta - t_min)
    prev, cur = np.ones_like(t), gamma * t + (1.0 - gamma)
    for rho in _ratios(sigma, steps):
        prev, cur = cur, rho * (gamma * t + 1.0 - gamma) * cur + (1.0 - rho) * prev
    return cur


def _ratio(k: int, z: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """T_k(z) / T_k(σ) for real z and σ > 1 (broadcast), without overflow."""
    ts = np.arccosh(sigma)
    inv = 2.0 * np.exp(-k * ts) / (1.0 + np.exp(-2.0 * k * ts))  # 1 / T_k(σ)
    inside = np.abs(z) <= 1.0
    tz = np.arccosh(np.maximum(np.abs(z), 1.0))
    outside = (np.exp(k * (tz - ts)) * (1.0 + np.exp(-2.0 * k * tz)) / (1.0 + np.exp(-2.0 * k * ts))
               * np.sign(z) ** k)
    return np.where(inside, np.cos(k * np.arccos(np.clip(z, -1.0, 1.0))) * inv, outside)


def _feasible(steps: int, n: int, lam: float):
    """The widest band top β for which ``steps`` steps meet the bounds for n iterations, or None."""
    t_min = min(0.0, 1.0 - 2.0 * lam)
    t_cut = RIPPLE ** (1.0 / n)  # t^n >= RIPPLE from here to 1
    t = np.append(np.linspace(t_cut, 1.0, _SAMPLES), t_min)
    beta = (1.0 - np.geomspace(1e-7, 1.0 - t_min, _BANDS + 1)[:-1])[:, None]
    sigma = (2.0 - t_min - beta) / (beta - t_min)
    q = _ratio(steps, (2.0 * t - t_min - beta) / (beta - t_min), sigma)
    ok = ((np.abs(q[:, :-1] - t[:-1] ** n).max(axis=1) <= TOLERANCE)
          & (np.abs(q[:, -1]) <= RIPPLE)  # at t_min: the band's ripple 1 / T_K(σ)
          & (q[:, 0] <= RIPPLE))  # so |q| <= RIPPLE from t_min to t_cut (q rises above the band)
    hits = np.flatnonzero(ok)
    return float(beta[hits[0], 0]) if hits.size else None


@lru_cache(maxsize=256)
def plan(iterations: int, lam: float):
    """(per step (ρ γ, ρ - 1), β, t_min) for ``iterations`` plain steps of size ``lam``; None when
    the plain steps cost no more."""
    n = int(iterations)
    t_min = min(0.0, 1.0 - 2.0 * lam)
    lo, hi, found = 1, int(np.ceil(n / STEP_COST)) - 1, None
    while lo <= hi:  # the fewest steps that meet the bounds (more steps only do better)
        mid = (lo + hi) // 2
        beta = _feasible(mid, n, lam)
        if beta is None:
            lo = mid + 1
        else:
            hi, found = mid - 1, (mid, beta)
    if found is None:
        return None
    steps, beta = found
    gamma = 2.0 / (2.0 - t_min - beta)
    sigma = (2.0 - t_min - beta) / (beta - t_min)
    coeffs = [(gamma, 0.0)] + [(rho * gamma, rho - 1.0) for rho in _ratios(sigma, steps)]
    return tuple(coeffs), beta, t_min
