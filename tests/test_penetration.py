"""The measurement after collision resolution agrees with an independent computation."""

import numpy as np

from foldsmooth_addon.core.body import Body
from foldsmooth_addon.core.penetration import measure
from winding import distance_to_mesh, inside_mask


def test_measure_counts_and_depth_match_winding_numbers_and_exact_distance():
    import trimesh
    ball = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    box = trimesh.creation.box(extents=(0.6, 0.6, 0.6))
    box.apply_translation((1.1, 0.0, 0.0))  # overlaps the ball
    bodies = [Body(m.vertices, m.faces, name=n) for m, n in ((ball, "ball"), (box, "box"))]
    rng = np.random.default_rng(4)
    pts = rng.uniform(-1.6, 1.6, (3000, 3)).astype(np.float32)
    got = measure(pts, bodies)
    ins_ball = inside_mask(pts, ball.vertices, ball.faces)
    ins_box = inside_mask(pts, box.vertices, box.faces)
    inside = ins_ball | ins_box
    assert 300 < inside.sum() < 2700 and got.inside == int(inside.sum())
    depth = np.zeros(len(pts))
    for mask, m in ((ins_ball, ball), (ins_box, box)):
        depth[mask] = np.maximum(depth[mask], distance_to_mesh(pts[mask], m.vertices, m.faces))
    np.testing.assert_allclose(got.max_depth, depth.max(), rtol=1e-6)
    in_boxes = np.zeros(len(pts), bool)
    for m in (ball, box):
        in_boxes |= np.all((pts >= m.bounds[0]) & (pts <= m.bounds[1]), axis=1)
    assert got.checked == int(in_boxes.sum()) and got.queried > 0
    outside = measure(pts[~inside], bodies)
    assert outside.inside == 0 and outside.max_depth == 0.0
    assert measure(pts, []) == measure(pts[:0], bodies) == type(got)(0, 0, 0.0, 0)
