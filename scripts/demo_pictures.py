"""The demo's pictures: Workbench renders of one display object (any positions, any vertex
colours) with the body, red marks for vertices inside the body, a labelled sheet composed with
numpy, labels drawn by Blender's own font engine (``blf`` into an ``imbuf``), and an MP4 encoded
by Blender's FFmpeg through the sequencer. Images are (H, W, 4) float arrays, top row first.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import blf
import bpy
import imbuf
import numpy as np

BACKGROUND = (1.0, 1.0, 1.0)
BODY_COLOUR = (0.62, 0.62, 0.64, 1.0)
CLOTH_COLOUR = (0.80, 0.66, 0.46, 1.0)
INSIDE_COLOUR = (0.85, 0.05, 0.05)
LABEL_HEIGHT = 34


@contextmanager
def quiet():
    """Blender's own console lines (``Fra:`` … ``Saved:``) go to a log while a render or save
    runs, so the demo's progress stays readable; the log is shown if the call fails."""
    log = tempfile.TemporaryFile(mode="w+")
    saved = [os.dup(1), os.dup(2)]
    for fd in (1, 2):
        os.dup2(log.fileno(), fd)
    try:
        yield
    except BaseException:
        for fd, old in zip((1, 2), saved):
            os.dup2(old, fd)
        log.seek(0)
        print(log.read()[-3000:])
        raise
    finally:
        for fd, old in zip((1, 2), saved):
            os.dup2(old, fd)
            os.close(old)
        log.close()


def heat_colours(w) -> np.ndarray:
    """A blue → cyan → green → yellow → red ramp for values in [0, 1], RGBA (linear)."""
    stops = np.array([[0.05, 0.10, 0.60], [0.0, 0.55, 0.85], [0.15, 0.70, 0.20], [0.95, 0.85, 0.05], [0.85, 0.05, 0.02]])
    x = np.clip(np.asarray(w, np.float64), 0, 1) * (len(stops) - 1)
    i = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - i)[:, None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    return np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1).astype(np.float32)


class Stage:
    """The render set-up: a camera on the skirt, Workbench with vertex colours, the body parts
    coloured grey and one display object whose positions and colours each picture sets."""

    def __init__(self, scene, template_mesh, body_objects, size):
        self.scene = scene
        mesh = template_mesh.copy()
        mesh.name = "Demo Display"
        for group in list(mesh.attributes):
            if group.name.startswith("fs_"):
                mesh.attributes.remove(mesh.attributes[group.name])
        self.display = bpy.data.objects.new("Demo Display", mesh)
        scene.collection.objects.link(self.display)
        self.colour = mesh.color_attributes.new("demo_colour", "FLOAT_COLOR", "POINT")
        _make_default(mesh, self.colour)
        for obj in body_objects:
            attr = obj.data.color_attributes.get("demo_colour") or obj.data.color_attributes.new(
                "demo_colour", "FLOAT_COLOR", "POINT")
            attr.data.foreach_set("color", np.tile(np.float32(BODY_COLOUR), len(obj.data.vertices)))
            _make_default(obj.data, attr)
        self.shown = {o.name for o in body_objects} | {self.display.name}
        cam_data = bpy.data.cameras.new("Demo Camera")
        cam_data.lens = 50
        self.camera = bpy.data.objects.new("Demo Camera", cam_data)
        scene.collection.objects.link(self.camera)
        self.camera.location = (0.95, -1.38, 1.14)
        target = np.array([0.0, 0.0, 0.74])
        direction = target - np.array(self.camera.location)
        from mathutils import Vector
        self.camera.rotation_euler = Vector(direction).to_track_quat("-Z", "Y").to_euler()
        scene.camera = self.camera
        r = scene.render
        r.engine = "BLENDER_WORKBENCH"
        r.resolution_x, r.resolution_y = size
        r.resolution_percentage = 100
        r.film_transparent = False
        r.image_settings.file_format = "PNG"
        scene.view_settings.view_transform = "Standard"
        sh = scene.display.shading
        sh.light, sh.color_type, sh.show_cavity = "STUDIO", "VERTEX", True
        sh.cavity_type, sh.curvature_ridge_factor, sh.curvature_valley_factor = "BOTH", 1.0, 1.0
        scene.world = scene.world or bpy.data.worlds.new("Demo World")
        scene.world.color = BACKGROUND

    def show(self, positions, colours=None):
        mesh = self.display.data
        mesh.vertices.foreach_set("co", np.asarray(positions, np.float32).ravel())
        c = colours if colours is not None else np.tile(np.float32(CLOTH_COLOUR), (len(positions), 1))
        self.colour.data.foreach_set("color", np.asarray(c, np.float32).ravel())
        mesh.update()

    def render(self, path: Path, frame: int, positions, colours=None, marks=None) -> np.ndarray:
        """Render the display object with these positions at ``frame`` (the body's pose);
        ``marks``: world points drawn as red dots over the picture (seen through the body)."""
        scene = self.scene
        scene.frame_set(frame)
        for obj in scene.objects:
            obj.hide_render = obj.name not in self.shown
        self.show(positions, colours)
        scene.render.filepath = str(path)
        with quiet():
            bpy.ops.render.render(write_still=True)
        img = load(path)
        if marks is not None and len(marks):
            img = self.draw_marks(img, marks)
            save(img, path)
        return img

    def draw_marks(self, img, points, radius=2.5):
        h, w = img.shape[:2]
        dg = bpy.context.evaluated_depsgraph_get()
        proj = np.array(self.camera.calc_matrix_camera(dg, x=w, y=h)) @ np.array(self.camera.matrix_world.inverted())
        hom = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], axis=1) @ proj.T
        xy = hom[:, :2] / hom[:, 3:4]
        px, py = (xy[:, 0] + 1) * 0.5 * w, (1 - xy[:, 1]) * 0.5 * h
        yy, xx = np.mgrid[0:h, 0:w]
        out = img.copy()
        hit = np.zeros((h, w), bool)
        for x, y in zip(px, py):
            x0, x1, y0, y1 = int(x - radius - 1), int(x + radius + 2), int(y - radius - 1), int(y + radius + 2)
            if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
                continue
            x0, y0 = max(x0, 0), max(y0, 0)
            hit[y0:y1, x0:x1] |= (xx[y0:y1, x0:x1] - x) ** 2 + (yy[y0:y1, x0:x1] - y) ** 2 <= radius ** 2
        out[hit, :3] = INSIDE_COLOUR
        return out


#: Size of the heat map's colour bar (pixels), drawn at the panel's lower left.
BAR = (150, 10)


def colour_bar(img) -> None:
    """The heat ramp from 0 to 1 as a bar 22 px above the panel's lower left (labels beside)."""
    h = img.shape[0]
    ramp = heat_colours(np.linspace(0, 1, BAR[0]))
    y0 = h - 22 - BAR[1]
    img[y0:y0 + BAR[1], 8:8 + BAR[0]] = ramp[None]


def _make_default(mesh, attr):
    """The colour attribute Workbench shows (the rendered one) and the one shown in the viewport."""
    mesh.color_attributes.active_color = attr
    mesh.color_attributes.default_color_name = attr.name


def load(path: Path) -> np.ndarray:
    img = bpy.data.images.load(str(path), check_existing=False)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[::-1].copy()


def save(pixels: np.ndarray, path: Path) -> None:
    h, w = pixels.shape[:2]
    img = bpy.data.images.new("demo_save", w, h, alpha=True)
    img.pixels.foreach_set(np.ascontiguousarray(pixels[::-1], np.float32).ravel())
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    with quiet():
        img.save()
    bpy.data.images.remove(img)


def grid(cells, columns, gap=6, label_height=LABEL_HEIGHT) -> tuple[np.ndarray, list]:
    """Cells (images of one size) in rows of ``columns`` with a label bar above each: the sheet
    and the label positions (x, y from the top) for :func:`write_labelled`."""
    h, w = cells[0].shape[:2]
    rows = -(-len(cells) // columns)
    sheet = np.ones((rows * (h + label_height + gap) + gap, columns * (w + gap) + gap, 4), np.float32)
    spots = []
    for k, cell in enumerate(cells):
        r, c = divmod(k, columns)
        x, y = gap + c * (w + gap), gap + r * (h + label_height + gap)
        sheet[y + label_height:y + label_height + h, x:x + w] = cell
        spots.append((x, y))
    return sheet, spots


def write_labelled(pixels: np.ndarray, path: Path, texts) -> None:
    """Save ``pixels`` with text drawn by Blender's font engine; ``texts``: (x, y from the top,
    text, size, rgb) — y is the top of the text line."""
    save(pixels, path)
    h = pixels.shape[0]
    ibuf = imbuf.load(str(path))
    font = 0
    with blf.bind_imbuf(font, ibuf):
        for x, y, text, size, rgb in texts:
            blf.size(font, size)
            blf.color(font, *rgb, 1.0)
            for k, line in enumerate(text.split("\n")):
                blf.position(font, x, h - y - size * (1.25 * k + 1), 0)
                blf.draw_buffer(font, line)
    imbuf.write(ibuf, filepath=str(path))


def encode_mp4(frame_paths, path: Path, size, fps=12) -> None:
    """An H.264 MP4 of these PNG frames, through Blender's sequencer and FFmpeg."""
    scene = bpy.data.scenes.new("Demo Video")
    try:
        editor = scene.sequence_editor_create()
        strips = editor.strips if hasattr(editor, "strips") else editor.sequences
        first = Path(frame_paths[0])
        strip = strips.new_image("frames", str(first), 1, 1)
        for p in frame_paths[1:]:
            strip.elements.append(Path(p).name)
        scene.frame_start, scene.frame_end = 1, len(frame_paths)
        r = scene.render
        r.resolution_x, r.resolution_y = size
        r.resolution_percentage = 100
        r.fps = fps
        if hasattr(r.image_settings, "media_type"):  # Blender 5: video formats are a media type
            r.image_settings.media_type = "VIDEO"
        r.image_settings.file_format = "FFMPEG"
        r.ffmpeg.format, r.ffmpeg.codec, r.ffmpeg.constant_rate_factor = "MPEG4", "H264", "HIGH"
        r.filepath = str(path)
        with quiet(), bpy.context.temp_override(scene=scene):
            bpy.ops.render.render(animation=True, scene=scene.name)
    finally:
        bpy.data.scenes.remove(scene)
