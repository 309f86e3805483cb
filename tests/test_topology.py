import numpy as np
import pytest

from foldsmooth_addon.core.topology import MAX_TABLE_WIDTH, Topology, topology_for
from meshes import fan, grid, lists_to_polygons, neighbour_sets, ngon_disk


def _neighbours_from_topology(topo):
    out = []
    for v in range(topo.n_verts):
        row = topo.nbr_idx[v][topo.nbr_valid[v]].tolist()
        hv = np.flatnonzero(topo.high_verts == v)
        if hv.size:
            i = hv[0]
            row = topo.high_nbrs[topo.high_ptr[i]:topo.high_ptr[i + 1]].tolist()
        out.append(sorted(row))
    return out


def test_grid_counts_and_boundary():
    pos, fs, fz, cv = grid(5, 4)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    assert topo.edges.shape[0] == 4 * 4 + 5 * 3  # horizontal + vertical edges
    assert topo.interior_edges.size == topo.edges.shape[0] - 2 * (4 + 3)
    assert topo.boundary.sum() == 2 * (5 + 4) - 4
    assert topo.nonmanifold_edges.size == 0 and not topo.loose.any()
    corner = 0  # (0,0): boundary neighbours are (1,0) and (0,1)
    assert sorted(topo.boundary_nbrs[corner]) == [1, 5]
    assert not topo.boundary[6]


@pytest.mark.parametrize("builder", ["grid", "ngon", "fan"])
def test_neighbours_match_independent_lists(builder):
    if builder == "grid":
        pos, fs, fz, cv = grid(6, 5)
        faces = [list(cv[s:s + n]) for s, n in zip(fs, fz)]
    elif builder == "ngon":
        pos, faces = ngon_disk()
    else:
        pos, faces = fan(64)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    assert _neighbours_from_topology(topo) == neighbour_sets(len(pos), faces)
    if builder == "fan":
        assert topo.nbr_idx.shape[1] <= MAX_TABLE_WIDTH
        assert 0 in topo.high_verts.tolist() and topo.valence[0] == 64


def test_triangles_edges_faces_and_nonmanifold():
    # Three triangles sharing edge (0, 1): a non-manifold fin; plus a loose vertex 5.
    tris = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    topo = Topology.from_triangles(6, tris)
    e01 = np.flatnonzero((topo.edges[:, 0] == 0) & (topo.edges[:, 1] == 1))[0]
    assert topo.edge_face_count[e01] == 3
    assert topo.nonmanifold_edges.tolist() == [e01]
    assert topo.loose.tolist() == [False] * 5 + [True]
    assert topo.interior_edges.size == 0


def test_interior_edge_faces_are_the_two_sharing_faces():
    pos, fs, fz, cv = grid(3, 3)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    faces = [set(cv[s:s + n]) for s, n in zip(fs, fz)]
    for e, (f0, f1) in zip(topo.interior_edges, topo.interior_edge_faces):
        u, v = topo.edges[e]
        assert f0 != f1 and {u, v} <= faces[f0] and {u, v} <= faces[f1]


def test_out_of_order_polygons_and_bad_input():
    # Polygons listed out of corner order give the same edges.
    fs = np.array([4, 0]); fz = np.array([4, 4]); cv = np.array([0, 1, 4, 3, 1, 2, 5, 4])
    topo = Topology.from_polygons(6, fs, fz, cv)
    assert topo.edges.shape[0] == 7
    with pytest.raises(ValueError, match="outside"):
        Topology.from_polygons(3, [0], [3], [0, 1, 7])
    with pytest.raises(ValueError, match="at least 3"):
        Topology.from_polygons(3, [0], [2], [0, 1])


def test_fingerprint_tracks_topology():
    pos, fs, fz, cv = grid(4, 4)
    a = Topology.from_polygons(len(pos), fs, fz, cv)
    b = Topology.from_polygons(len(pos), fs, fz, cv)
    cv2 = cv.copy(); cv2[[0, 1]] = cv2[[1, 0]]
    c = Topology.from_polygons(len(pos), fs, fz, cv2)
    assert a.fingerprint == b.fingerprint != c.fingerprint


def test_topology_for_reuses_until_the_topology_changes():
    pos, fs, fz, cv = grid(6, 6)
    a = topology_for(len(pos), fs, fz, cv)
    assert topology_for(len(pos), fs.astype(np.int32), fz, cv.astype(np.int32)) is a
    cv2 = cv.copy(); cv2[[0, 1]] = cv2[[1, 0]]
    b = topology_for(len(pos), fs, fz, cv2)
    assert b is not a and b.fingerprint != a.fingerprint
    assert topology_for(len(pos), fs, fz, cv) is a


def test_mean_edge_length_matches_trimesh():
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    topo = Topology.from_triangles(len(m.vertices), m.faces)
    assert abs(topo.mean_edge_length(m.vertices) - m.edges_unique_length.mean()) < 1e-5
    assert topo.edges.shape[0] == len(m.edges_unique)
