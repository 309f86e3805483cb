"""Every core setting has a layer property (default, limits, units), presets round-trip through
the properties, the fold size re-derives a preset's lengths, and the stack's other operators."""

import dataclasses
import math

import numpy as np
import pytest

from addon_fixtures import local_positions

bpy = pytest.importorskip("bpy")

from foldsmooth_addon.core import presets  # noqa: E402
from foldsmooth_addon.core.collision import CollisionSettings  # noqa: E402
from foldsmooth_addon.core.pipeline import LayerSettings  # noqa: E402


def _leaves(cls, prefix=""):
    """Dotted paths of every leaf setting of a settings dataclass (nested ones expanded)."""
    nested = {"detection": "DetectionSettings", "weights": "WeightSettings", "smoothing": "SmoothSettings",
              "collision": "CollisionSettings"}
    out = []
    hints = {f.name: f for f in dataclasses.fields(cls)}
    for name, f in hints.items():
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if name == "collision":
            out += _leaves(CollisionSettings, prefix + "collision.")
        elif dataclasses.is_dataclass(default):
            out += _leaves(type(default), prefix + name + ".")
        elif name in nested:
            raise AssertionError(name)
        else:
            out.append(prefix + name)
    return out


def _core_value(path, root):
    for part in path.split("."):
        root = getattr(root, part)
    return root


@pytest.fixture
def layer(addon):
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=20, y_subdivisions=20, size=2.0)
    bpy.ops.foldsmooth.stack_add()
    stack = bpy.context.object.foldsmooth
    stack.layers.add().uid = "t"
    return stack.layers[0]


def test_every_core_setting_is_a_property_with_the_core_default(addon, layer):
    table = {path: (prop, toggle) for path, prop, toggle in addon.settings.FIELDS}
    leaves = set(_leaves(LayerSettings)) - {"name"}
    assert leaves - set(table) == set(addon.settings.UNEXPOSED)  # nothing forgotten
    assert set(table) <= leaves  # nothing stale
    core = LayerSettings(collision=CollisionSettings())
    rna = layer.bl_rna.properties
    for path, (prop, toggle) in table.items():
        value = _core_value(path, core)
        assert rna[prop].description, prop
        if value is None:
            assert toggle is not None and rna[toggle].default is False, path
            continue
        default = rna[prop].default if rna[prop].type != "ENUM" else rna[prop].default
        if isinstance(value, float):
            assert default == pytest.approx(value, rel=1e-6), path
        else:
            assert default == value, path
    assert layer.bl_rna.properties["ang_max"].subtype == "ANGLE"
    for prop in ("thickness", "fold_size", "fold_height", "smooth_width", "spread_distance", "d_max"):
        assert rna[prop].unit == "LENGTH", prop


def test_limits_match_the_core_validation(addon, layer):
    rna = layer.bl_rna.properties
    for prop, low, high in (("factor", 0, 1), ("leave_ratio", 0, 1), ("temporal_blend", 0, 1), ("smooth_keep", 0, 1),
                            ("spread_rings", 0, 100), ("weight_iterations", 0, 1000), ("detection_mu", -1.5, 0),
                            ("ang_max", 0, math.pi), ("collision_every", 1, 10_000), ("offset_lambda", 0, 1)):
        assert (rna[prop].hard_min, rna[prop].hard_max) == pytest.approx((low, high)), prop


def test_presets_round_trip_through_the_properties(addon, layer):
    for name in presets.PRESETS:
        addon.settings.apply_preset(layer, name, 0.02)
        expected = presets.preset_layer(name, 0.02)
        got = addon.settings.layer_settings(layer)
        assert got.collision is not None and got.collision.thickness == pytest.approx(0.01)
        for path in set(_leaves(LayerSettings)) - {"name"} - set(addon.settings.UNEXPOSED):
            if path.startswith("collision."):
                continue
            a, b = _core_value(path, got), _core_value(path, expected)
            assert (a == pytest.approx(b, rel=1e-6)) if isinstance(b, float) else a == b, (name, path)
        assert layer.preset == name and layer.name == expected.name


def test_fold_size_rederives_the_preset_lengths(addon, layer):
    addon.settings.apply_preset(layer, "smooth-big-folds", 0.02)
    layer.fold_size = 0.5  # as the artist types it in the panel
    expected = presets.preset_layer("smooth-big-folds", 1.0, fold_size=0.5)
    assert layer.spread_distance == pytest.approx(expected.weights.spread_distance, rel=1e-6)
    assert layer.smooth_width == pytest.approx(expected.smooth_width, rel=1e-6)
    assert layer.fold_height == pytest.approx(expected.detection.fold_height, rel=1e-6)
    layer.preset = ""  # a hand-made layer: nothing else changes
    layer.fold_size = 0.1
    assert layer.smooth_width == pytest.approx(expected.smooth_width, rel=1e-6)


def test_freeze_remove_and_recompute_from_start(addon, cloth_blend):
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    scene = bpy.context.scene
    cloth = bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    bpy.ops.foldsmooth.stack_add(preset="smooth-all")
    stack = cloth.foldsmooth
    out = stack.output
    scene.frame_set(12)
    assert not stack.history and "jumped" in json_note(stack) or "first" in json_note(stack)
    assert bpy.ops.foldsmooth.recompute_from_start() == {"FINISHED"}
    assert stack.history and stack.last_frame == 12
    now = local_positions(out.data).copy()

    assert bpy.ops.foldsmooth.freeze(target="OBJECT") == {"FINISHED"}
    frozen = bpy.data.objects["Cloth FoldSmooth Frame 12"]
    np.testing.assert_array_equal(local_positions(frozen.data), now)
    assert bpy.ops.foldsmooth.freeze(target="SHAPE_KEY") == {"FINISHED"}
    key = out.data.shape_keys.key_blocks["FoldSmooth Frame 12"]
    co = np.empty(len(key.data) * 3, np.float32)
    key.data.foreach_get("co", co)
    np.testing.assert_array_equal(co.reshape(-1, 3), now)
    scene.frame_set(13)  # with shape keys on the output, playback still shows the live result
    assert stack.last_error == "", stack.last_error
    dg = bpy.context.evaluated_depsgraph_get()
    ev = np.empty(len(out.data.vertices) * 3, np.float32)
    out.evaluated_get(dg).data.vertices.foreach_get("co", ev)
    assert np.abs(ev.reshape(-1, 3) - now).max() > 1e-5
    np.testing.assert_allclose(ev.reshape(-1, 3), local_positions(out.data), atol=1e-6)

    bpy.context.view_layer.objects.active = out  # an output finds its source
    assert bpy.ops.foldsmooth.stack_remove(delete_output=True) == {"FINISHED"}
    assert "Cloth FoldSmooth" not in bpy.data.objects and not cloth.foldsmooth.uid


def json_note(stack):
    import json
    return json.loads(stack.last_stats)["note"]


def test_write_vertex_groups_off_keeps_the_attributes(addon, cloth_blend):
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    cloth = bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    bpy.ops.foldsmooth.stack_add()
    stack = cloth.foldsmooth
    stack.write_vertex_groups = False
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    bpy.context.scene.frame_set(20)
    out = stack.output
    assert "Smooth Small Folds Fold" not in out.vertex_groups
    assert {"fs_smooth_small_folds_fold", "fs_smooth_small_folds_smooth"} <= set(out.data.attributes.keys())
    stack.write_vertex_groups = True
    bpy.context.scene.frame_set(21)
    assert "Smooth Small Folds Fold" in out.vertex_groups


def test_a_presets_open_depth_takes_out_cloth_left_deep_in_an_open_body(addon, layer):
    """A sleeve of 8 mm edges that the simulation left dented 17 mm (two edges) into an open arm
    (a tube without caps, as a character's arm often is): with every preset's open depth (three
    edges) no vertex stays inside; with one edge, 4-15 stayed up to 17 mm deep (the core's fixed
    5 cm took them out on this garment and would take a cloth 100× larger otherwise)."""
    import scenes
    from foldsmooth_addon.body_query import body_from_arrays
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.topology import Topology

    arm_r, segments, length = 0.05, 48, 0.6
    av, af = scenes.tube(arm_r, arm_r, length + 0.2, segments, 40)
    av[:, 0] -= 0.1
    tris = np.array([t for f in af for t in ((f[0], f[1], f[2]), (f[0], f[2], f[3]))])  # facing out
    arm = body_from_arrays(av, tris, name="arm")
    assert not arm.closed
    sv, sf = scenes.tube(0.056, 0.056, length, 64, 60)
    theta, x = np.arctan2(sv[:, 2], sv[:, 1]), sv[:, 0]
    r = (0.056 + 0.002 * np.sin(23 * theta) + 0.0015 * np.sin(2 * np.pi * x / 0.03)
         - 0.021 * np.exp(-((x - length / 2) / 0.05) ** 2 - ((theta - 1.0) / 0.5) ** 2))
    sv[:, 1], sv[:, 2] = r * np.cos(theta), r * np.sin(theta)
    faces = np.array(sf)
    topo = Topology.from_polygons(len(sv), np.arange(len(faces)) * 4, np.full(len(faces), 4), faces.ravel())
    edge = topo.mean_edge_length(sv)
    inner = arm_r * np.cos(np.pi / segments)  # the polygonal arm's faces: inside within this radius, surely
    depth = inner - np.hypot(sv[:, 1], sv[:, 2])  # in the input
    assert depth.max() > 2 * edge and (depth > edge).sum() > 20
    for name in presets.PRESETS:
        addon.settings.apply_preset(layer, name, edge)
        settings = addon.settings.layer_settings(layer)
        assert settings.collision.open_depth == pytest.approx(3 * edge)
        out = run_layer(topo, sv, settings, bodies=[arm]).positions
        inside = np.hypot(out[:, 1], out[:, 2]) < inner
        assert not inside.any(), (name, int(inside.sum()))


def test_a_preset_leaves_its_move_step_off_and_ready(addon, layer):
    """Every preset leaves Limit Moves off (``LayerSettings.move_step`` None) with the step ready at
    half an edge of the cloth it was applied to (a fixed length would be a different step on a
    cloth modelled in centimetres); switched on, the layer limits its moves by it."""
    for name in presets.PRESETS:
        addon.settings.apply_preset(layer, name, 0.03)
        assert not layer.use_move_step and addon.settings.layer_settings(layer).move_step is None
        assert layer.move_step == pytest.approx(0.015)
        layer.use_move_step = True
        assert addon.settings.layer_settings(layer).move_step == pytest.approx(0.015)
        layer.use_move_step = False


def test_switching_a_preset_to_taubin_keeps_the_layer_stable(addon, layer):
    """Every preset smooths with λ 0.8, with which no valid μ is stable (Taubin's pass grows the
    finest wrinkles: the cloth blew up, 3.5e30 edges in 20 frames, with no error): picking Taubin
    (for the layer, inside Delta Mush, or for detection) takes Taubin's own pair; a λ changed
    after it gets a μ that is stable with it, where one is, else the layer's error says why.
    Stability is checked against the gain of a pass over the mesh's spectrum computed here."""
    from foldsmooth_addon.core.smoothing import TAUBIN_MAX_GAIN

    def gain(lam, mu):
        k = np.linspace(0.0, 2.0, 2001)
        return np.abs((1 - lam * k) * (1 - mu * k)).max()

    for name in presets.PRESETS:
        for method, inner in (("TAUBIN", "LAPLACIAN"), ("DELTA_MUSH", "TAUBIN")):
            addon.settings.apply_preset(layer, name, 0.02)
            assert gain(0.8, -0.8696) > 1.5 and layer.smooth_lambda == pytest.approx(0.8)  # the case
            layer.delta_inner = inner
            layer.smooth_method = method
            layer.detection_method = "TAUBIN"
            got = addon.settings.layer_settings(layer)  # the core validates it: no error
            for s in (got.smoothing, got.detection.smoothing):
                assert s.mu < -s.lam and gain(s.lam, s.mu) <= TAUBIN_MAX_GAIN, (name, method, s.lam, s.mu)
            layer.smooth_lambda = 0.3
            s = addon.settings.layer_settings(layer).smoothing
            assert s.lam == pytest.approx(0.3) and gain(s.lam, s.mu) <= TAUBIN_MAX_GAIN
    layer.smooth_lambda, layer.smooth_mu = 0.3, -0.31
    layer.smooth_lambda = 0.28  # still stable: kept
    assert layer.smooth_mu == pytest.approx(-0.31)
    layer.smooth_mu = -0.87  # set by hand, unstable: the layer's error, not a blown-up cloth
    with pytest.raises(ValueError, match="grows the mesh's finest wrinkles"):
        addon.settings.layer_settings(layer)


def test_a_preset_on_coarse_cloth_fits_its_lengths_to_it(addon):
    """On a coarse sheet (8 × 8 vertices over 2 m) every preset's new layer runs: its fold size
    lowered so that its smoothing width and fold size stay within the sheet's size (Smooth Big
    Folds' width was 1.5 × the sheet, and the layer failed as it was added)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=7, y_subdivisions=7, size=2.0)
    cloth = bpy.context.object
    bpy.ops.foldsmooth.stack_add()
    stack = cloth.foldsmooth
    size = float(np.linalg.norm([2.0, 2.0, 0.0]))
    for name in presets.PRESETS:
        assert bpy.ops.foldsmooth.layer_add(preset=name) == {"FINISHED"}
    bpy.context.scene.frame_set(2)
    for layer in stack.layers:
        assert layer.error == "", (layer.name, layer.error)
        assert layer.smooth_width <= size and (layer.target == "ALL" or layer.fold_size <= size)
    big = stack.layers[1]
    edge = 2.0 / 7
    assert big.fold_size < presets.preset_layer("smooth-big-folds", edge).detection.fold_size
