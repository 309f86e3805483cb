"""Cloth set-ups from sweep 14 (h2): a cloth whose object is moved, turned and scaled unevenly
(its output then is too), a body that moves as a whole. Each test fails without the fix it
guards (see the commit messages)."""

import importlib
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from addon_fixtures import local_positions
from winding import _point_triangle_nearest, distance_to_mesh
from foldsmooth_addon.core.geometry import affine_inverse

bpy = pytest.importorskip("bpy")


def _affine(rng, scale):
    from mathutils import Euler, Matrix
    m = Matrix.LocRotScale(rng.uniform(-50, 50, 3).tolist(), Euler(rng.uniform(-3, 3, 3).tolist()), scale)
    shear = Matrix.Shear("XY", 4, (0.3, -0.2))  # a child of a non-uniformly scaled, turned parent
    return np.array(m @ shear, dtype=np.float64)


def test_affine_inverse_is_the_inverse():
    rng = np.random.default_rng(3)
    for scale in ((1, 1, 1), (1.0, 0.9, 1.05), (100, 0.01, 3), (-1, 1, 1)):
        m = _affine(rng, scale)
        np.testing.assert_allclose(affine_inverse(m), np.linalg.inv(m), rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="singular"):
        affine_inverse(np.diag([1.0, 0.0, 1.0, 1.0]))


@pytest.fixture
def no_lapack_inverse(monkeypatch):
    """Calls of ``np.linalg.inv`` made meanwhile: on an OpenBLAS numpy a 4 × 4 inverse is a
    threaded LAPACK solve, 1.5-2.8 ms a call on a busy 2-core machine (9 µs on one thread)."""
    calls = []
    inv = np.linalg.inv

    def counted(a, *args, **kwargs):
        calls.append(np.shape(a))
        return inv(a, *args, **kwargs)
    monkeypatch.setattr(np.linalg, "inv", counted)
    return calls


def test_a_frame_of_a_moved_unevenly_scaled_cloth_inverts_no_matrix_with_lapack(addon, cloth_blend, no_lapack_inverse):
    """The output of a cloth moved, turned and scaled (1, 0.9, 1.05) gets its positions in its own
    space (evaluate._local): by np.linalg.inv every frame (1.5-2.8 ms a call on an oversubscribed machine)."""
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    cloth = bpy.data.objects["Cloth"]
    cloth.location, cloth.rotation_euler, cloth.scale = (0.3, -0.2, 0.1), (0.2, 0.0, 0.5), (1.0, 0.9, 1.05)
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    scene = bpy.context.scene
    output = cloth.foldsmooth.output
    evaluate = importlib.import_module(addon.__name__ + ".evaluate")
    no_lapack_inverse.clear()
    for frame in (10, 11):
        scene.frame_set(frame)
        result = evaluate.evaluate_frame(scene, bpy.context.evaluated_depsgraph_get(), cloth, frame)
        m = np.array(output.matrix_world)
        assert not np.allclose(m, np.eye(4))
        world = local_positions(output.data).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        np.testing.assert_allclose(world, result.positions, atol=2e-6)  # the output shows the result
    assert no_lapack_inverse == []


def test_a_body_moved_as_a_whole_maps_points_without_a_lapack_inverse(addon, no_lapack_inverse):
    """A body that moved rigidly since its tree was built keeps the tree, the points mapped back
    into it (BVHQuery.moved): by np.linalg.inv per body per frame."""
    from mathutils import Euler, Matrix
    body_query = importlib.import_module(addon.__name__ + ".body_query")
    from scenes import capsule
    verts, faces = capsule(0.15, 0.4, 24, 6)
    tris = np.array([(f[0], f[k], f[k + 1]) for f in faces for k in range(1, len(f) - 1)])
    query = body_query.BVHQuery(verts, tris)
    rot = np.array(Matrix.LocRotScale((0.4, -0.1, 0.2), Euler((0.3, 0.1, 0.7)), (1, 1, 1)))
    moved_verts = verts @ rot[:3, :3].T + rot[:3, 3]
    no_lapack_inverse.clear()
    moved = query.moved(moved_verts, 1e-6, 1e-6)
    assert moved is not None and no_lapack_inverse == []
    pts = np.random.default_rng(5).uniform(moved_verts.min(0) - 0.1, moved_verts.max(0) + 0.1, (300, 3))
    face = moved.nearest_face(pts, np.inf)
    t = tris[face]
    near = _point_triangle_nearest(pts, moved_verts[t[:, 0]], moved_verts[t[:, 1]], moved_verts[t[:, 2]])
    np.testing.assert_allclose(np.linalg.norm(near - pts, axis=1), distance_to_mesh(pts, moved_verts, tris), atol=1e-6)


def test_the_bake_report_and_the_panel_count_cloth_edges_through_the_body(addon):
    """Issue 12 asks for the cloth edges that cut a body in the stats: the core counted them
    (``edges_cutting``), the bake's report and the panel's status did not show them. A tablecloth
    sliding over a sharp cube (``scenes.sliding_box``) has some; the count is the segments that
    cross the cube's triangles."""
    import scenes
    from test_overlap import segments_cross
    from foldsmooth_addon.core.pipeline import CollisionSettings
    from foldsmooth_addon.core.presets import preset_layer
    bake = importlib.import_module(addon.__name__ + ".bake")  # (before the scene's factory reset unloads it)
    evaluate = importlib.import_module(addon.__name__ + ".evaluate")
    scene = scenes.sliding_box()
    bodies = scene.all_bodies()
    layer = replace(preset_layer("smooth-big-folds", scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    results = scenes.play(scene, layer, bodies)
    e = np.asarray(scene.topo.edges)
    exact = []
    for r, (cube,) in zip(results, bodies):
        p = r.positions.astype(np.float64)
        exact.append(int(segments_cross(p[e[:, 0]], p[e[:, 1]], cube.verts[cube.tris]).sum()))
    assert sum(exact) > 0
    assert [bake.layer_figures(r.stats, r)["edges_cutting"] for r in results] == exact
    row = [(SimpleNamespace(name="Smooth Big Folds"), None, None)]
    panel = [evaluate._layer_stats(row, SimpleNamespace(layers=[r]))[0]["edges_cutting"] for r in results]
    assert panel == exact
