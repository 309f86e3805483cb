"""``core.turning``: each vertex's turn from one frame to the next, against motions whose turns
are known (a rigid motion, a sheet rolled onto a cylinder, a stretch, a fold)."""

import numpy as np

from foldsmooth_addon.core import turning
from foldsmooth_addon.core.topology import Topology
from meshes import flared_tube, grid


def _rotation(axis, angle):
    """Rodrigues' rotation matrix (independent of the module's polar decomposition)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def _angle(rot):
    return np.degrees(np.arccos(np.clip(0.5 * (np.einsum("...ii", rot) - 1.0), -1.0, 1.0)))


def test_a_rigid_motion_turns_every_vertex_by_its_rotation():
    pos, fs, fz, cv = flared_tube(48, 20)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    rot = _rotation((0.3, -0.5, 0.8), np.radians(20.0))
    moved = pos.astype(np.float64) @ rot.T + (0.4, -1.0, 2.0)
    turns = turning.turns(topo, pos, moved)
    assert np.abs(turns - rot).max() < 1e-5
    np.testing.assert_allclose(turning.turned(turns, np.eye(3)[[0] * len(pos)]), np.tile(rot[:, 0], (len(pos), 1)),
                               atol=1e-5)


def test_a_sheet_rolled_onto_a_cylinder_turns_with_its_tangent():
    """A flat strip rolled (without stretching) onto a cylinder of radius 1: the cloth at arc
    length s turns by s radians about the axis, as each part of it does."""
    n = 61
    pos, fs, fz, cv = grid(n, 9, size=1.5)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    s = pos[:, 0].astype(np.float64)  # arc length along x, the axis along y
    rolled = np.stack([np.sin(s), pos[:, 1], 1.0 - np.cos(s)], axis=1)
    turns = turning.turns(topo, pos, rolled)
    expected = np.degrees(s)
    inner = (s > 0.2) & (s < 1.3)  # away from the strip's ends, where the neighbourhood is one-sided
    assert expected[inner].max() > 30.0  # the case: the strip's far part turns more than MAX_TURN
    kept = inner & (expected < turning.MAX_TURN - 3)
    err = np.abs(_angle(turns[kept]) - expected[kept])
    assert err.max() < 1.0, err.max()
    axis = turns[kept][:, [2, 0, 1], [1, 2, 0]] - turns[kept][:, [1, 2, 0], [2, 0, 1]]
    assert (np.abs(axis[:, 1]) > 0.99 * np.linalg.norm(axis, axis=1)).all()  # about y
    np.testing.assert_array_equal(turns[inner & (expected > turning.MAX_TURN + 3)], np.eye(3)[None].repeat(
        int((inner & (expected > turning.MAX_TURN + 3)).sum()), axis=0))  # more: folding, not turning


def test_a_stretch_does_not_turn():
    """Stretched along x and squeezed along y, cloth whose neighbourhood is symmetric does not
    turn (one cut by the border, a corner's, is fitted a turn of a few degrees)."""
    pos, fs, fz, cv = grid(20, 20)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    turns = turning.turns(topo, pos, pos.astype(np.float64) * (1.3, 0.8, 1.0)).reshape(20, 20, 3, 3)
    inner = turns[turning.RINGS:-turning.RINGS, turning.RINGS:-turning.RINGS]
    assert np.abs(inner - np.eye(3)).max() < 1e-6
    assert _angle(turns).max() < 5.0
