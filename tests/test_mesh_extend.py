"""Artist-mesh extension and displacement transfer between two meshes of a layer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import Delaunay

from bunraku.mesh import coverage, extend_artist_mesh, mesh_from_alpha, transfer_displacements


def layer_and_inner_artist_mesh():
    a = np.zeros((240, 320), np.uint8)
    cv2.ellipse(a, (160, 120), (130, 80), 0, 0, 360, 255, -1, cv2.LINE_AA)
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([160.5 + 118 * np.cos(t), 120.5 + 70 * np.sin(t)], 1)  # meshed inside
    inner = np.stack([160.5 + 60 * np.cos(t[::3]), 120.5 + 35 * np.sin(t[::3])], 1)
    v = np.concatenate([ring, inner, [[160.5, 120.5]]])
    return a, v, Delaunay(v).simplices.astype(np.int32)


def test_extension_keeps_artist_vertices_and_closes_the_rim():
    a, av, at = layer_and_inner_artist_mesh()
    assert coverage(a, av, at) < 0.95
    v, t, nearest = extend_artist_mesh(a, av, at)
    np.testing.assert_array_equal(v[:len(av)], av)
    assert len(v) > len(av)
    assert coverage(a, v, t) == 1.0
    np.testing.assert_array_equal(nearest[:len(av)], np.arange(len(av)))
    d = np.linalg.norm(v[len(av):, None] - av[None], axis=2)
    np.testing.assert_array_equal(nearest[len(av):], d.argmin(axis=1))


def test_extension_needs_an_artist_mesh():
    with pytest.raises(ValueError, match="artist mesh"):
        extend_artist_mesh(np.zeros((4, 4), np.uint8), np.zeros((0, 2)), np.zeros((0, 3)))


def linear_field(p, k):
    A = np.array([[0.01, -0.02], [0.03, 0.005]]) * (k + 1)
    return p @ A.T + np.array([1.0, -2.0]) * k


def test_transfer_reproduces_a_linear_field_inside_and_is_exact_on_vertices():
    a, av, at = layer_and_inner_artist_mesh()
    off = np.stack([linear_field(av, k) for k in range(3)])  # (3, N, 2)
    g = mesh_from_alpha(a)
    out = transfer_displacements(av, at, off, g.vertices_px)
    assert out.shape == (3, g.vertex_count, 2)
    hull = Delaunay(av)
    inside = hull.find_simplex(g.vertices_px) >= 0
    assert inside.sum() > 30
    want = np.stack([linear_field(g.vertices_px, k) for k in range(3)])
    np.testing.assert_allclose(out[:, inside], want[:, inside], atol=1e-9)
    np.testing.assert_allclose(transfer_displacements(av, at, off, av), off, atol=1e-9)


def test_transfer_outside_uses_nearest_or_inverse_distance():
    v = np.array([[0, 0], [1, 0], [0, 1.0]])
    t = np.array([[0, 1, 2]])
    off = np.array([[[1, 0], [0, 1], [2, 2.0]]])
    far = np.array([[3.0, -0.1]])
    np.testing.assert_allclose(transfer_displacements(v, t, off, far, outside="nearest"), [[[0, 1]]])
    w = 1 / np.linalg.norm(v - far, axis=1) ** 2  # Shepard, power 2, all 3 vertices
    np.testing.assert_allclose(transfer_displacements(v, t, off, far)[0, 0],
                               (w[:, None] * off[0]).sum(0) / w.sum())
    inside = np.array([[0.25, 0.25]])
    np.testing.assert_allclose(transfer_displacements(v, t, off, inside)[0, 0],
                               0.5 * off[0, 0] + 0.25 * off[0, 1] + 0.25 * off[0, 2])
    with pytest.raises(ValueError, match="src_offsets"):
        transfer_displacements(v, t, off[:, :2], far)
    with pytest.raises(ValueError, match="outside"):
        transfer_displacements(v, t, off, far, outside="linear")
    assert transfer_displacements(v, t, off, np.zeros((0, 2))).shape == (1, 0, 2)


def test_extension_survives_duplicate_artist_vertices():
    a, av, at = layer_and_inner_artist_mesh()
    av2 = np.concatenate([av, av[:1]])  # artists' meshes do carry duplicates
    v, t, nearest = extend_artist_mesh(a, av2, at)
    np.testing.assert_array_equal(v[:len(av2)], av2)
    assert (0 in t) != (len(av2) - 1 in t)  # Qhull keeps one copy; the other stays unused
    assert coverage(a, v, t) == 1.0
