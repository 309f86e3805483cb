"""Named starting points for a layer, defined once and scaled to the mesh.

Every length in a preset is a multiple of the cloth's mean edge length, so a preset behaves the
same on a 1 m and a 100 m garment and on coarse and fine meshes; iteration counts follow from
the fold widths through ``foldsize`` on each mesh the layer runs on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .pipeline import FOLD_HEIGHT_RATIO, DetectionSettings, LayerSettings, WeightSettings
from .smoothing import SmoothSettings

LAM = 0.8  # stable for uniform steps on quad and triangle meshes, and fewer iterations than 0.5
#: Temporal stabilisation of every preset with detection (see ``WeightSettings``), measured on
#: simulated cloth (tests/test_motion.py: a swinging skirt, and a sheet settling on a box):
#: 5× fewer seeds entering or leaving per frame than without, output jitter below the input's.
#: Every detecting preset: the fold weight rises with the filtered score from half the
#: threshold up (``SEED_SOFTNESS``), no jump at it; a seed stays until its score is under 0.15 of
#: the threshold (0.25 left smooth-big-folds on the bending sleeve 4.96× under the unstabilised
#: seed flips once the hem no longer scored, 5.03× with 0.15, the kept-from-first bound; the
#: jitter of every scene within 0.015); a fold that goes has its score decay by 0.85 a frame and its weight fall by at
#: most 0.25 a frame. A fold that appears scoring s × the threshold is a seed after k frames,
#: ``1 - rise^k > 1 / s``, with ``rise`` the preset's ``score_rise``:
#:
#: - presets that smooth the folds they find (``BIG``) follow them *fast in*: no rise filter (a seed
#:   on the frame its score crosses the threshold; hysteresis holds it after), weight rise
#:   unlimited. Smoothing a fold late makes the cloth form it, then flatten it: two motions where
#:   the input had one (smooth-big-folds on a sheet settling on a cube: jitter ×1.22 late, ×1.006
#:   fast; with collision ×1.012 with a rise of 0.3, ×1.000 without);
#: - the preset that keeps the folds it finds (``SMALL``) protects them a little later: rise 0.6 (a
#:   fold scoring 2× is a seed after 2 frames, 1.5×: 3), weight rise 0.25 a frame. Protecting on
#:   the raw score follows its flicker (more jitter, more of the wrinkles beside the folds kept);
#:   waiting for the score to settle (rise 0.85) let most folds of moving cloth go unprotected,
#:   since a fold moves on before its score at one vertex settles: on a sleeve on a bending arm
#:   the weight at the seeds the frames find was 0.54 (0.85 with 0.6), with 1.46× the seed flips.
SCORE_BLEND = 0.85
SEED_SOFTNESS = 0.5
LEAVE_RATIO = 0.15
WEIGHT_STEP = 0.25
#: (score_rise, weight_rise) of presets that smooth the folds they find, and of those that keep them
FAST_IN = (0.0, 1.0)
KEPT_IN = (0.6, WEIGHT_STEP)


@dataclass(frozen=True)
class Preset:
    label: str
    description: str
    target: str
    fold_edges: float  # boundary between small and big folds, in mean edge lengths
    position: bool = True
    angle: bool = False
    ang_max_deg: float = 25.0
    keep: float = 0.1  # fraction of the smoothed folds' amplitude left by the layer's smoothing
    smooth_width: float = 1.0  # width (× fold size) of the folds the layer's smoothing removes
    method: str = "LAPLACIAN"
    spread: float = 0.5  # rings of spreading, × fold size in edge lengths (folds are that wide)
    weight_iterations: int = 3
    falloff: str = "LINEAR"
    fold_height: float = FOLD_HEIGHT_RATIO  # detection sensitivity, × fold size (see DetectionSettings)
    relief: bool = False  # DetectionSettings.curvature_relief


PRESETS = {
    "smooth-small-folds": Preset(
        "Smooth Small Folds", "Remove wrinkles narrower than the fold size, keep the big folds (the 2-D animation look)",
        target="SMALL", fold_edges=6.0, keep=0.1, smooth_width=1.0, spread=0.5, weight_iterations=4),
    "smooth-big-folds": Preset(
        "Smooth Big Folds", "Reduce big, distracting folds; small wrinkles stay",
        target="BIG", fold_edges=6.0, keep=0.15, smooth_width=2.5, spread=1.0, weight_iterations=6, falloff="CONSTANT",
        fold_height=0.02, relief=True),  # a fold of width F from a tenth of F tall (smooth-small-folds: a sixth);
    # so sensitive that without the relief a garment's own curvature scores: every vertex of a
    # plain tube of radius 12 edges or less was a seed, and the whole tube was smoothed 8 mm thinner
    "cleanup-crumpling": Preset(
        "Clean Up Crumpling", "Find crumpled, stuck cloth by its sharp angle changes and smooth it away",
        target="BIG", fold_edges=3.0, position=False, angle=True, ang_max_deg=35.0, keep=0.05,
        smooth_width=1.5, spread=0.7, weight_iterations=3),
    "smooth-all": Preset(
        "Smooth All", "Plain smoothing everywhere (or where painted), no detection",
        target="ALL", fold_edges=4.0, keep=0.2, smooth_width=1.0, spread=0.0, weight_iterations=0),
}


def preset_layer(name: str, edge_length: float, fold_size: float | None = None) -> LayerSettings:
    """The preset ``name`` as concrete layer settings for a cloth of this mean edge length, scaled
    to folds of ``fold_size`` (scene units; None: the preset's size in edge lengths)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    if not (np.isfinite(edge_length) and edge_length > 0):
        raise ValueError(f"edge_length must be a positive length, not {edge_length}")
    if fold_size is not None and not (np.isfinite(fold_size) and fold_size > 0):
        raise ValueError(f"fold_size must be a positive length, not {fold_size}")
    p = PRESETS[name]
    fold_size = p.fold_edges * edge_length if fold_size is None else float(fold_size)
    rise, weight_rise = KEPT_IN if p.target == "SMALL" else FAST_IN
    # the detection mesh's border smoothed along itself, as the layer's: smoothed freely, a hem
    # was pulled up into the cloth there and scored as a fold (a fold-free flared skirt of 40 × 18
    # vertices lost 83 mm of its hem's radius to smooth-big-folds, 29 mm at 64 × 48; now none)
    detection = DetectionSettings(
        position=p.position, angle=p.angle, along_normal=True, ang_max=float(np.radians(p.ang_max_deg)),
        smoothing=SmoothSettings("LAPLACIAN", 10, LAM, boundary="ALONG", chebyshev=True), fold_size=fold_size,
        fold_height=p.fold_height * fold_size, curvature_relief=p.relief)
    return LayerSettings(
        name=p.label, target=p.target, detection=detection,
        weights=WeightSettings(spread_distance=p.spread * fold_size, falloff=p.falloff, smooth_iterations=p.weight_iterations,
                               hysteresis=True, leave_ratio=LEAVE_RATIO, score_blend=SCORE_BLEND, score_rise=rise,
                               seed_softness=SEED_SOFTNESS, weight_step=WEIGHT_STEP, weight_rise=weight_rise),
        smoothing=SmoothSettings(p.method, 10, LAM, -0.53, boundary="ALONG", chebyshev=p.method == "LAPLACIAN"),
        smooth_width=p.smooth_width * fold_size, smooth_keep=p.keep, keep_shape=True)
