"""bunraku.mesh.mesh_from_alpha: the recipe, its frames, determinism, degenerate layers."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest
from PIL import Image
from scipy.spatial import Delaunay

from bunraku.mesh import EmptyLayerWarning, coverage, layer_mesh, mesh_from_alpha, mesh_stats
from bunraku.mesh.contour import MAX_MASK_SIDE, silhouette
from bunraku.rig.model import Canvas, Mesh


def disc(h=200, w=300, centre=(150, 100), r=70, value=255):
    a = np.zeros((h, w), np.uint8)
    cv2.circle(a, centre, r, value, -1, lineType=cv2.LINE_AA)
    return a


def signed_area2(v, t):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def test_disc_mesh_is_well_formed_and_covers():
    a = disc()
    m = mesh_from_alpha(a, budget=110, seed=0)
    assert m.vertices_px.dtype == np.float64 and m.vertices_px.shape[1] == 2
    assert m.triangles.dtype == np.int32 and m.uvs.dtype == np.float32
    assert 60 <= m.vertex_count <= 110
    # ~55% of the budget on the outline, the rest inside
    assert abs(m.boundary_count - 0.55 * 110) <= 6
    np.testing.assert_allclose(m.uvs, m.vertices_px / (300, 200), atol=1e-6)
    assert (m.vertices_px >= 0).all() and (m.vertices_px <= (300, 200)).all()
    assert (signed_area2(m.vertices_px, m.triangles) > 0).all()
    assert np.array_equal(np.unique(m.triangles), np.arange(m.vertex_count))
    assert coverage(a, m.vertices_px, m.triangles) == 1.0
    # the outline sits ~3 px outside the drawn edge (the dilation), not on it
    d = np.linalg.norm(m.vertices_px[:m.boundary_count] - (150.5, 100.5), axis=1)
    assert d.min() > 70 and d.max() < 76


def test_same_seed_is_byte_identical_and_seed_changes_interior():
    a = disc()
    m1, m2 = mesh_from_alpha(a, seed=7), mesh_from_alpha(a, seed=7)
    for f in ("vertices_px", "triangles", "uvs"):
        assert getattr(m1, f).tobytes() == getattr(m2, f).tobytes()
    m3 = mesh_from_alpha(a, seed=8)
    assert np.array_equal(m1.vertices_px[:m1.boundary_count], m3.vertices_px[:m3.boundary_count])
    assert not np.array_equal(m1.vertices_px, m3.vertices_px)


def test_every_island_gets_its_own_outline():
    a = disc(h=200, w=600, centre=(100, 100), r=60)
    cv2.circle(a, (520, 60), 15, 255, -1)  # a detached lock
    m = mesh_from_alpha(a)
    b = m.vertices_px[:m.boundary_count]
    near_lock = np.linalg.norm(b - (520.5, 60.5), axis=1) < 20
    assert near_lock.sum() >= 3
    # arc-length budget: the big island's outline gets about 4x the small one's
    assert 2.5 < (len(b) - near_lock.sum()) / near_lock.sum() < 6


def test_threshold_is_strictly_above_4():
    a = np.zeros((50, 50), np.uint8)
    a[10:20, 10:20] = 4
    with pytest.warns(EmptyLayerWarning):
        assert mesh_from_alpha(a).vertex_count == 0
    a[30:40, 30:40] = 5
    m = mesh_from_alpha(a)
    assert m.vertices_px[:, 0].min() > 25  # only the alpha-5 square is content


def test_empty_alpha_gives_empty_mesh_and_warning():
    with pytest.warns(EmptyLayerWarning, match="no alpha above 4"):
        m = mesh_from_alpha(np.zeros((64, 32), np.uint8))
    assert m.vertices_px.shape == (0, 2) and m.triangles.shape == (0, 3) and m.uvs.shape == (0, 2)
    assert coverage(np.zeros((64, 32), np.uint8), m.vertices_px, m.triangles) == 1.0


@pytest.mark.parametrize("dilate_px", [0, 3])
def test_one_pixel_is_covered(dilate_px):
    a = np.zeros((40, 40), np.uint8)
    a[17, 23] = 255
    m = mesh_from_alpha(a, dilate_px=dilate_px)
    assert m.face_count >= 1
    assert coverage(a, m.vertices_px, m.triangles) == 1.0
    assert (m.vertices_px >= 0).all() and (m.vertices_px <= 40).all()


@pytest.mark.parametrize("dilate_px", [0, 3])
@pytest.mark.parametrize("kind", ["row", "column", "diagonal"])
def test_one_pixel_line_is_covered(kind, dilate_px):
    a = np.zeros((80, 120), np.uint8)
    if kind == "row":
        a[40, 10:110] = 255
    elif kind == "column":
        a[5:75, 60] = 255
    else:
        cv2.line(a, (10, 5), (110, 75), 255, 1)
    m = mesh_from_alpha(a, dilate_px=dilate_px)
    assert coverage(a, m.vertices_px, m.triangles) == 1.0
    assert m.vertex_count <= 110


def test_noise_floor_alone_is_empty_and_does_not_turn_a_layer_into_its_box():
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 5, (300, 300)).astype(np.uint8)  # all alpha <= 4
    with pytest.warns(EmptyLayerWarning):
        assert mesh_from_alpha(noise).vertex_count == 0
    a = np.maximum(noise, disc(300, 300, (150, 150), 60))
    m = mesh_from_alpha(a)
    s = mesh_stats(a, m.vertices_px, m.triangles)
    assert s["coverage"] == 1.0
    assert s["mesh_area_over_box"] < 0.15  # a disc of r 63 in a 300^2 box: 0.139
    m0 = mesh_from_alpha(a, threshold=0)  # the paper's failure: alpha > 0 meshes the box
    assert mesh_stats(a, m0.vertices_px, m0.triangles)["mesh_area_over_box"] > 0.99


def test_huge_layer_is_meshed_at_bounded_resolution():
    n = 8192
    a = np.zeros((n, n), np.uint8)
    cv2.ellipse(a, (4000, 4200), (3000, 2500), 20, 0, 360, 255, -1)
    cv2.circle(a, (7900, 300), 120, 255, -1)
    sil = silhouette(a, 4, 3)
    assert sil.scale > 1 and max(sil.dilated.shape) <= MAX_MASK_SIDE + 2 * (3 // sil.scale + 2)
    m = mesh_from_alpha(a)
    assert 60 <= m.vertex_count <= 110
    # every content texel is inside the mesh (with all faces kept it is the vertices' hull)
    ys, xs = np.nonzero(a[::7, ::7] >= 8)
    pts = np.stack([xs * 7 + 0.5, ys * 7 + 0.5], axis=1)
    assert (Delaunay(m.vertices_px).find_simplex(pts) >= 0).all()
    assert (m.vertices_px >= 0).all() and (m.vertices_px <= n).all()


def test_content_touching_the_texture_edge_is_covered_to_the_edge():
    a = np.full((60, 90), 255, np.uint8)  # a fully opaque layer
    m = mesh_from_alpha(a)
    assert coverage(a, m.vertices_px, m.triangles) == 1.0
    assert m.vertices_px.min(0).tolist() == [0, 0] and m.vertices_px.max(0).tolist() == [90, 60]


def test_many_tiny_islands_stay_within_budget_and_covered():
    a = np.zeros((400, 400), np.uint8)
    for y in range(10, 400, 20):
        for x in range(10, 400, 20):
            a[y:y + 3, x:x + 3] = 255  # 400 islands of 3x3
    m = mesh_from_alpha(a, budget=110)
    assert m.vertex_count <= 110
    assert coverage(a, m.vertices_px, m.triangles) == 1.0
    paper = mesh_from_alpha(a, budget=110, hull_guard=False)
    assert coverage(a, paper.vertices_px, paper.triangles) < 1.0  # what the guard is for


def test_dropping_faces_keeps_a_valid_mesh_with_fewer_faces():
    a = np.zeros((200, 300), np.uint8)
    cv2.ellipse(a, (150, 100), (120, 20), 30, 0, 360, 255, -1)  # a thin diagonal sliver
    full = mesh_from_alpha(a)
    dropped = mesh_from_alpha(a, drop_faces=True)
    assert dropped.face_count < full.face_count
    assert np.array_equal(np.unique(dropped.triangles), np.arange(dropped.vertex_count))
    assert coverage(a, dropped.vertices_px, dropped.triangles) <= coverage(a, full.vertices_px, full.triangles)


def test_budget_below_a_triangle_is_refused():
    with pytest.raises(ValueError, match="budget"):
        mesh_from_alpha(disc(), budget=2)


def test_layer_mesh_is_in_the_shared_frame():
    canvas = Canvas(1000, 800)
    rgba = np.zeros((200, 300, 4), np.uint8)
    rgba[:, :, 3] = disc()
    box = (420, 130, 300, 200)
    mesh = layer_mesh(rgba, box, canvas)
    assert isinstance(mesh, Mesh)
    m = mesh_from_alpha(rgba[:, :, 3])
    np.testing.assert_allclose(canvas.to_pixels(mesh.vertices), m.vertices_px + (420, 130), atol=1e-3)
    np.testing.assert_array_equal(mesh.triangles, m.triangles)
    np.testing.assert_array_equal(mesh.uvs, m.uvs)


def test_real_atlas_tiles_are_covered(samples_dir):
    """Tiles of a real texture atlas: many real anti-aliased, multi-island alpha shapes."""
    atlas = np.asarray(Image.open(samples_dir / "Hiyori" / "Hiyori.2048" / "texture_00.png"))
    alpha = np.ascontiguousarray(atlas[:, :, 3])
    ours, undilated = [], []
    for y in range(0, alpha.shape[0], 512):
        for x in range(0, alpha.shape[1], 512):
            t = np.ascontiguousarray(alpha[y:y + 512, x:x + 512])
            if (t >= 8).sum() < 100:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                m = mesh_from_alpha(t)
                u = mesh_from_alpha(t, dilate_px=0, hull_guard=False)
            ours.append(coverage(t, m.vertices_px, m.triangles))
            undilated.append(coverage(t, u.vertices_px, u.triangles))
    assert len(ours) >= 8
    assert min(ours) >= 0.999
    assert np.mean(ours) > np.mean(undilated)


def test_example_character_layers_are_fully_covered():
    from bunraku.example import build_example_rig

    rig = build_example_rig()
    for layer in rig.layers:
        a = layer.texture[:, :, 3]
        m = mesh_from_alpha(a)
        assert coverage(a, m.vertices_px, m.triangles) == 1.0, layer.id
        mesh = layer_mesh(layer.texture, layer.box, rig.canvas)
        assert mesh.vertex_count == m.vertex_count <= 110
        lo, hi = rig.canvas.to_frame(layer.box[:2]), rig.canvas.to_frame(
            (layer.box[0] + layer.box[2], layer.box[1] + layer.box[3]))
        assert (mesh.vertices >= lo - 1e-5).all() and (mesh.vertices <= hi + 1e-5).all()
