"""Open collision bodies in a real simulation, through the headless bake (bpy module): a cloth
resting on a floor whose normals point down (FoldSmooth's open bodies are one-sided: the side
their normals point to is their outside)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_fixtures import stack_on  # noqa: E402
from cloth_scene import save_dropped_cloth  # noqa: E402
from foldsmooth_addon.core import pointcache as pc  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
FRAMES = 24


@pytest.fixture(scope="module")
def floor_blend(tmp_path_factory):
    """A 1 m cloth (32 × 32 vertices) dropped from 20 cm onto a 3 m plane at z = 0 ("Ground", the
    simulation's collider, normals up), simulated and baked; "Floor", the body given to FoldSmooth,
    is the same plane with its normals down (Blender's collision takes a plane's normal side as
    its outside too: with them down, the cloth falls through it). All at the origin, untransformed."""
    import bmesh
    path = tmp_path_factory.mktemp("floor") / "floor.blend"
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    ground = bpy.context.object
    ground.name = "Ground"
    ground.modifiers.new("Collision", "COLLISION")
    floor = ground.copy()
    floor.data = ground.data.copy()
    floor.name = "Floor"
    floor.modifiers.clear()
    scene.collection.objects.link(floor)
    bm = bmesh.new()
    bm.from_mesh(floor.data)
    bmesh.ops.reverse_faces(bm, faces=bm.faces)
    bm.to_mesh(floor.data)
    bm.free()
    assert floor.data.polygons[0].normal.z < 0 < ground.data.polygons[0].normal.z
    save_dropped_cloth(path, scene, 31, 1.0, 0.2, FRAMES)
    return path


def test_a_floor_facing_down_is_taken_the_way_the_cloth_lies(floor_blend, tmp_path):
    """The cloth lands on the floor and rests on it: the bake keeps it on top (before, every
    vertex near the one-sided floor was behind it and went through it), and its log warns, on
    the frames where the cloth is near the floor, that the floor faces away from the cloth."""
    out = subprocess.run([sys.executable, str(SCRIPT), "--blend", str(floor_blend), "--setup", "Cloth",
                          "--preset", "smooth-small-folds", "--body", "Floor", "--output", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    _, baked = pc.read(tmp_path / "out" / "Cloth FoldSmooth.pc2")
    assert baked.shape[0] == FRAMES
    low = baked[:, :, 2].min(axis=1)
    landed = (low < 0.05).nonzero()[0]
    assert landed.size >= FRAMES // 3, low  # the cloth reached the floor
    assert low.min() > 0.0, low
    warned = [line for line in out.stdout.splitlines() if "faces away from the cloth" in line]
    assert warned and all("'Floor'" in line for line in warned), out.stdout[-3000:]
    assert len(warned) >= landed.size


def test_the_panel_names_the_floor_taken_the_other_way(addon, floor_blend):
    """Played in the panel (the stack's Python API), frame after frame: the layer's statistics
    name the floor on the frames the cloth rests on it, and the output stays on top of it."""
    import json
    bpy.ops.wm.open_mainfile(filepath=str(floor_blend))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    stack_on(cloth, bpy.data.objects["Floor"])
    turned = []
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        assert cloth.foldsmooth.last_error == "", cloth.foldsmooth.last_error
        turned.append(json.loads(cloth.foldsmooth.last_stats)["layers"][0]["bodies_turned"])
        out = cloth.foldsmooth.output
        co = np.empty(len(out.data.vertices) * 3, np.float32)
        out.data.vertices.foreach_get("co", co)
        assert co[2::3].min() + out.matrix_world.translation.z > 0.0, frame
    assert sum(t == ["Floor"] for t in turned) >= FRAMES // 3 and all(t in ([], ["Floor"]) for t in turned), turned
