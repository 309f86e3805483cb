"""Bodies with some faces wound against the rest (an imported or mirrored proxy) are wound one
way (``core.orient``) before they become bodies: closed, so the cloth is kept out of them, not
pushed into them through the flipped faces. Checked against trimesh's winding and against
winding numbers of the faces as they were."""

import json

import numpy as np
import pytest
import trimesh

from addon_fixtures import evaluated_positions, stack_on
from foldsmooth_addon.core.body import Body
from foldsmooth_addon.core.orient import consistent_winding
from winding import inside_mask

bpy = pytest.importorskip("bpy")


def _sphere():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def _flip(tris, rows):
    out = tris.copy()
    out[rows] = tris[rows][:, [0, 2, 1]]
    return out


def test_the_flipped_minority_of_each_patch_is_turned_back():
    v, t = _sphere()
    assert consistent_winding(t) is None  # wound one way already: nothing to do
    rng = np.random.default_rng(7)
    flipped = rng.random(len(t)) < 0.3
    bad = _flip(t, flipped)
    assert not Body(v, bad).closed
    fixed = consistent_winding(bad)
    np.testing.assert_array_equal(fixed, t)  # exactly the flipped faces turned, corner order as before
    assert Body(v, fixed).closed and trimesh.Trimesh(v, fixed, process=False).is_winding_consistent
    # two patches (a second sphere beside, mostly flipped: it keeps the way most of its faces go)
    second = rng.random(len(t)) < 0.8
    both = np.concatenate([bad, _flip(t, second) + len(v)])
    fixed = consistent_winding(both)
    np.testing.assert_array_equal(fixed[:len(t)], t)
    np.testing.assert_array_equal(fixed[len(t):], _flip(t, np.ones(len(t), bool)) + len(v))
    body = Body(np.concatenate([v, v + 3.0]), fixed)
    assert body.closed  # the second one wound inwards: the body's volume sign turns them all
    probe = np.array([[0.0, 0.0, 0.0], [3.0, 3.0, 3.0], [1.5, 1.5, 1.5]])
    np.testing.assert_array_equal(body.classify(probe).inside, [True, True, False])


def test_a_strip_that_cannot_be_wound_one_way_is_left_as_it_can_be():
    """A Möbius strip: no winding agrees across every edge; the walk leaves one seam of
    disagreeing edges and nothing fails."""
    n = 24
    u = np.arange(n)
    top, bottom = u, u + n
    quads = np.stack([top, (top + 1) % n, bottom[(u + 1) % n], bottom], axis=1)
    quads[-1] = [n - 1, n, 0, 2 * n - 1]  # the last quad joins the ends with a half turn
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    out = consistent_winding(_flip(tris, np.arange(0, len(tris), 3)))
    assert out is not None and out.shape == tris.shape
    assert np.array_equal(np.sort(out, axis=1), np.sort(tris, axis=1))  # the same triangles


def test_cloth_on_a_body_with_flipped_faces_is_kept_out_of_it(addon, cloth_blend):
    """The sphere the cloth drapes, a third of its faces flipped (Blender's Flip): the body is
    closed and the cloth stays out of it (winding numbers of the faces as they were); before,
    cloth beside a flipped face was behind it, in its slab, and was pushed through it."""
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    cloth, body = bpy.data.objects["Cloth"], bpy.data.objects["Body"]
    body.scale = (1.05, 1.05, 1.05)  # the cached cloth dips into it: collision pushes
    body.data.calc_loop_triangles()
    tris = np.array([t.vertices[:] for t in body.data.loop_triangles])
    flipped = list(body.data.polygons)[::3]
    for polygon in flipped:
        polygon.flip()
    body.data.update()
    stack = stack_on(cloth, body)
    dg = bpy.context.evaluated_depsgraph_get()
    from foldsmooth_addon.body_query import bodies_from
    assert all(b.closed for b in bodies_from(body, dg))
    inside = []
    for frame in (10, 14, 18, 22):
        bpy.context.scene.frame_set(frame)
        assert stack.last_error == ""
        stats = json.loads(stack.last_stats)["layers"][0]
        out = evaluated_positions(stack.output, frame).astype(np.float64)
        verts = evaluated_positions(body, frame).astype(np.float64)
        inside.append((stats["pushed"], int(inside_mask(out, verts, tris).sum()), stats["inside_after"]))
        assert stats["faces_turned"] == {"Body": sum(len(p.vertices) - 2 for p in flipped)}  # their triangles
    assert all(count == 0 and after == 0 for _, count, after in inside), inside
    assert sum(pushed for pushed, _, _ in inside) > 100, inside  # the case: the collision pushes cloth


def test_the_bake_tells_of_the_turned_faces_once(addon, cloth_blend, tmp_path):
    """Through the headless bake: the report's layers count the turned triangles on every frame and
    the log says so once."""
    import subprocess
    import sys
    from pathlib import Path
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    body = bpy.data.objects["Body"]
    flipped = list(body.data.polygons)[::4]
    for polygon in flipped:
        polygon.flip()
    blend = tmp_path / "flipped.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    script = Path(__file__).resolve().parents[1] / "scripts" / "foldsmooth_bake.py"
    out = subprocess.run([sys.executable, str(script), "--blend", str(blend), "--setup", "Cloth", "--preset",
                          "smooth-small-folds", "--body", "Body", "--frames", "10-12", "--output", str(tmp_path / "out"),
                          "--report", str(tmp_path / "r.json")], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    count = sum(len(p.vertices) - 2 for p in flipped)
    told = [line for line in out.stdout.splitlines() if "wound against the rest" in line]
    assert told == [f"note: the body 'Body' has {count} triangles wound against the rest, turned to agree with it "
                    "(faces_turned in the report; Recalculate Normals fixes the mesh)"], out.stdout[-3000:]
    frames = json.loads((tmp_path / "r.json").read_text())["stacks"][0]["frames"]
    assert [f["layers"][0]["faces_turned"] for f in frames] == [{"Body": count}] * 3
