"""bunraku.mesh.coverage and the quad-grid baseline."""

from __future__ import annotations

import numpy as np
import pytest

from bunraku.mesh import EmptyLayerWarning, coverage, footprint, grid_mesh, mesh_from_alpha, mesh_stats
from bunraku.mesh.transfer import barycentric_locate

SQUARE = np.array([[0, 1, 2], [0, 2, 3]])


def test_footprint_counts_texel_centres_with_edges_included():
    corners = np.array([[0, 0], [4, 0], [4, 4], [0, 4.0]])
    assert footprint(corners, SQUARE, (6, 6)).sum() == 16
    fp = footprint(corners + 0.5, SQUARE, (6, 6))  # edges through texel centres 0.5 .. 4.5
    assert fp.sum() == 25 and fp[0:5, 0:5].all()
    assert footprint(corners, SQUARE[::-1, ::-1], (6, 6)).sum() == 16  # orientation-free


def test_footprint_matches_brute_force_on_random_triangles():
    rng = np.random.default_rng(3)
    v = rng.uniform(-5, 45, (30, 2))
    t = rng.integers(0, 30, (25, 3))
    yy, xx = np.mgrid[0:40, 0:50]
    centres = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], axis=1)
    owner, _ = barycentric_locate(v, t, centres)
    np.testing.assert_array_equal(footprint(v, t, (40, 50)).ravel(), owner >= 0)


def test_coverage_counts_only_perceptible_texels():
    a = np.zeros((10, 10), np.uint8)
    a[0:4, 0:4] = 255
    a[8, 8] = 7  # imperceptible, outside the mesh: does not count
    corners = np.array([[0, 0], [4, 0], [4, 4], [0, 4.0]])
    assert coverage(a, corners, SQUARE) == 1.0
    a[8, 8] = 8
    assert coverage(a, corners, SQUARE) == pytest.approx(16 / 17)
    s = mesh_stats(a, corners, SQUARE)
    assert s["uncovered"] == 1 and s["vertices"] == 4 and s["faces"] == 2
    assert s["silhouette_iou"] == pytest.approx(16 / 17)
    assert s["mesh_area_over_box"] == pytest.approx(16 / 81)
    assert s["on_content"] == pytest.approx(1 / 4)  # only (0, 0) sits on a drawn texel


def test_grid_covers_its_box_with_square_cells():
    a = np.zeros((100, 300), np.uint8)
    a[20:60, 30:230] = 255
    g = grid_mesh(a, 112)
    assert abs(g.vertex_count - 112) <= 12
    nx = len(np.unique(g.vertices_px[:, 0]))
    ny = len(np.unique(g.vertices_px[:, 1]))
    assert g.face_count == 2 * (nx - 1) * (ny - 1)
    assert abs((200 / (nx - 1)) / (40 / (ny - 1)) - 1) < 0.35
    s = mesh_stats(a, g.vertices_px, g.triangles)
    assert s["coverage"] == 1.0 and s["mesh_area_over_box"] == 1.0
    v, t = g.vertices_px, g.triangles
    e1, e2 = v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert (area2 > 0).all()
    np.testing.assert_allclose(g.uvs, v / (300, 100), atol=1e-6)


def test_grid_with_faces_dropped_hugs_the_content():
    a = np.zeros((200, 200), np.uint8)
    a[np.add.outer(np.arange(200), np.arange(200)) < 150] = 255  # a triangle
    full, dropped = grid_mesh(a, 400), grid_mesh(a, 400, drop_faces=True)
    assert dropped.face_count < full.face_count
    assert np.array_equal(np.unique(dropped.triangles), np.arange(dropped.vertex_count))
    s = mesh_stats(a, dropped.vertices_px, dropped.triangles)
    assert s["mesh_area_over_box"] < 0.8 and s["coverage"] > 0.98


def test_ours_needs_fewer_vertices_than_a_hugging_grid_at_equal_coverage():
    a = np.zeros((300, 300), np.uint8)
    yy, xx = np.mgrid[0:300, 0:300]
    a[(xx - 150) ** 2 / 120 ** 2 + (yy - 150) ** 2 / 60 ** 2 <= 1] = 255
    ours = mesh_from_alpha(a)
    c = coverage(a, ours.vertices_px, ours.triangles)
    g = grid_mesh(a, ours.vertex_count, drop_faces=True)
    assert coverage(a, g.vertices_px, g.triangles) < c


def test_grid_of_empty_layer_is_empty():
    with pytest.warns(EmptyLayerWarning):
        assert grid_mesh(np.zeros((5, 5), np.uint8), 100).vertex_count == 0
