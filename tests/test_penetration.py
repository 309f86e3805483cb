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


def test_measure_after_the_resolver_is_the_exact_classification_of_its_output():
    """The resolver's final pass asks the body about the very positions ``measure`` classifies
    again; the body's answers kept for them (bit for bit) make measure no less exact: the same
    count and depth as on fresh bodies (nothing asked before) and as the winding numbers, and
    measure queries fewer points than on fresh bodies."""
    import trimesh
    from foldsmooth_addon.core.collision import CollisionResolver, CollisionSettings
    from foldsmooth_addon.core.topology import Topology
    from meshes import grid

    ball = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    body = Body(ball.vertices, ball.faces)
    pos, fs, fz, cv = grid(48, 48, size=2.4)
    pos = pos.astype(np.float64) - [1.2, 1.2, 0]
    pos[:, 2] = 0.97 - 0.3 * (pos[:, 0] ** 2 + pos[:, 1] ** 2) + 0.03 * np.sin(40 * pos[:, 0])  # dips into the ball
    pos = pos.astype(np.float32)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    assert inside_mask(pos, ball.vertices, ball.faces).sum() > 100
    resolver = CollisionResolver(topo, body, CollisionSettings(thickness=0.01))
    out = resolver.final(pos)
    fresh = measure(out, Body(ball.vertices, ball.faces))
    again = measure(out, body)
    assert again.inside == fresh.inside == int(inside_mask(out, ball.vertices, ball.faces).sum()) == 0
    assert (again.checked, again.max_depth) == (fresh.checked, fresh.max_depth)
    assert again.queried < fresh.queried
    # and on positions the resolver did not settle (some inside): the same answers again
    moved = out - np.float32(0.03) * np.array([0, 0, 1], np.float32)
    first, second = measure(moved, body), measure(moved, body)
    ref = inside_mask(moved, ball.vertices, ball.faces)
    assert ref.sum() > 50 and first.inside == second.inside == int(ref.sum())
    assert first.max_depth == second.max_depth and second.queried < first.queried
    np.testing.assert_allclose(second.max_depth, distance_to_mesh(moved[ref], ball.vertices, ball.faces).max(),
                               rtol=1e-6)


def test_measure_takes_the_resolvers_support_planes_and_stays_exact():
    """With the resolver's certificate (a point beyond the body's extent along the normal of the
    triangle found nearest its vertex, or a neighbour's: outside the convex hull), ``measure``
    counts exactly what the winding numbers count, on the resolver's output and on positions
    dropped 3 cm into the ball, with far fewer queries on the output (pushed cloth lies beyond
    those planes); so it does with the certificate given only the triangles its seeds found."""
    import trimesh
    from foldsmooth_addon.core.collision import CollisionResolver, CollisionSettings
    from foldsmooth_addon.core.topology import Topology
    from meshes import grid

    ball = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    pos, fs, fz, cv = grid(48, 48, size=2.4)
    pos = pos.astype(np.float64) - [1.2, 1.2, 0]
    pos[:, 2] = 0.97 - 0.3 * (pos[:, 0] ** 2 + pos[:, 1] ** 2) + 0.03 * np.sin(40 * pos[:, 0])  # dips into the ball
    pos = pos.astype(np.float32)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    resolver = CollisionResolver(topo, Body(ball.vertices, ball.faces), CollisionSettings(thickness=0.01))
    out = resolver.final(pos)
    beyond = lambda bi, idx, pts, faces: resolver._beyond_support(bi, idx, pts, 0.0, faces)  # noqa: E731
    fresh = CollisionResolver(topo, Body(ball.vertices, ball.faces))  # no triangle known for any vertex
    seeds_only = lambda bi, idx, pts, faces: fresh._beyond_support(bi, idx, pts, 0.0, faces)  # noqa: E731
    for points in (out, out - np.float32(0.03) * np.array([0, 0, 1], np.float32)):
        ref = inside_mask(points, ball.vertices, ball.faces)
        plain = measure(points, Body(ball.vertices, ball.faces))
        for certificate in (beyond, seeds_only):
            got = measure(points, Body(ball.vertices, ball.faces), beyond=certificate)
            assert got.inside == plain.inside == int(ref.sum())
            assert (got.checked, got.max_depth) == (plain.checked, plain.max_depth)
    assert ref.sum() > 50
    plain = measure(out, Body(ball.vertices, ball.faces)).queried
    assert measure(out, Body(ball.vertices, ball.faces), beyond=beyond).queried < 0.5 * plain
    # the seeds' own triangles vouch for most points between them: about the seeds alone are asked
    assert measure(out, Body(ball.vertices, ball.faces), beyond=seeds_only).queried < 0.6 * plain


def test_measure_spreads_outside_answers_only_within_their_balls():
    """Points in mesh-like order (lines through a ball's surface, neighbours 2 mm apart, one just
    outside and the next just inside on many of them): the answers measure spreads from its
    seeds to the points next to them (``SEED_STRIDE``) give exactly the winding numbers' count and
    the exact deepest distance, with fewer queries than points."""
    import trimesh
    from foldsmooth_addon.core import penetration
    ball = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    rng = np.random.default_rng(11)
    dirs = rng.normal(size=(300, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    side = np.cross(dirs, rng.normal(size=(300, 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    t = np.arange(-20, 20) * 0.002 + rng.uniform(0, 0.002, (300, 1))  # through the surface
    pts = (dirs[:, None, :] * (1.0 + t[..., None]) + 0.1 * side[:, None, :] * t[..., None]).reshape(-1, 3)
    pts = pts.astype(np.float32)
    ref = inside_mask(pts, ball.vertices, ball.faces)
    got = measure(pts, Body(ball.vertices, ball.faces))
    assert 0.4 * len(pts) < ref.sum() < 0.6 * len(pts) and got.inside == int(ref.sum())
    np.testing.assert_allclose(got.max_depth, distance_to_mesh(pts[ref], ball.vertices, ball.faces).max(), rtol=1e-6)
    assert got.queried < len(pts) - len(pts) // (2 * penetration.SEED_STRIDE)
