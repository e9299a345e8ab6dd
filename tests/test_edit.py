"""``bunraku edit`` on the built-in example: each operation, the invariance check (and that
it catches corrupted edits), layer selection, and the CLI's one-line errors."""

from __future__ import annotations

import colorsys
import shutil

import numpy as np
import pytest
from PIL import Image

from bunraku.cli import main
from bunraku.edit import EditVerificationError, ops, select_layers, verify_edit
from bunraku.edit.preview import choose_poses
from bunraku.edit.write import edited_files
from bunraku.errors import UserError
from bunraku.example import example_bundle_path
from bunraku.fsio import write_tree
from bunraku.rig import load
from bunraku.rig.bundle import encode_png, rig_to_files, texture_paths


@pytest.fixture(scope="module")
def src():
    return example_bundle_path()


@pytest.fixture(scope="module")
def rig(src):
    return load(src)


def _index(rig, layer_id):
    return [l.id for l in rig.layers].index(layer_id)


def _edit(argv) -> int:
    return main(["edit", *[str(a) for a in argv]])


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("bunraku: error:"), err
    for n in needles:
        assert n in err, err
    return err


# ------------------------------------------------------------------ operations


def test_hsv_shift_matches_colorsys_and_identity_is_exact(rig):
    tex = rig.layers[_index(rig, "torso")].texture
    assert np.array_equal(ops.hsv_shift(tex[..., :3]), tex[..., :3])
    out = ops.hsv_shift(tex[..., :3], hue=120, saturation=0.5, value=0.8)
    ys, xs = np.nonzero(tex[..., 3] == 255)
    for y, x in list(zip(ys, xs))[:: max(1, len(ys) // 50)]:
        h, s, v = colorsys.rgb_to_hsv(*(tex[y, x, :3] / 255.0))
        want = np.array(colorsys.hsv_to_rgb((h + 1 / 3) % 1.0, s * 0.5, v * 0.8)) * 255
        assert np.abs(out[y, x].astype(float) - want).max() <= 1.0


def test_map_color_moves_only_pixels_within_tolerance(rig):
    tex = rig.layers[_index(rig, "ribbon")].texture
    src, dst, tol = np.array([220, 50, 70], np.uint8), np.array([50, 160, 220], np.uint8), 10.0
    out = ops.map_color(tex[..., :3], src, dst, tol)
    near = ops.color_distance(tex[..., :3], src) <= tol
    assert near.sum() > 1000
    assert np.array_equal(out[~near], tex[..., :3][~near])
    exact = np.all(tex[..., :3] == src, axis=-1)
    assert (ops.color_distance(out[exact], dst) < 1.0).all()


def test_replace_needs_same_size_unless_fit(rig):
    tex = rig.layers[_index(rig, "torso")].texture
    h, w = tex.shape[:2]
    img = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    assert np.array_equal(ops.replace_rgb((h, w), img, fit=False), img)
    with pytest.raises(UserError, match=rf"image is {w + 1}x{h} but the layer is {w}x{h}"):
        ops.replace_rgb((h, w), np.zeros((h, w + 1, 3), np.uint8), fit=False)
    assert ops.replace_rgb((h, w), np.zeros((7, 9, 3), np.uint8), fit=True).shape == (h, w, 3)


def test_finish_restores_alpha_and_protects(rig):
    tex = rig.layers[_index(rig, "torso")].texture
    rgb = np.zeros(tex.shape[:2] + (3,), np.uint8)
    keep = np.zeros(tex.shape[:2], bool)
    keep[: tex.shape[0] // 2] = True
    out = ops.finish(tex, rgb, keep)
    assert out.shape == tex.shape and np.array_equal(out[..., 3], tex[..., 3])
    assert np.array_equal(out[keep][:, :3], tex[keep][:, :3])
    assert not out[~keep][:, :3].any()


def test_skin_mask_protects_skin_not_cloth(rig):
    skin = ops.skin_model(rig)
    face = rig.layers[_index(rig, "face")].texture
    assert ops.skin_mask(face[face[..., 3] == 255][None, :, :3], skin).mean() >= ops.SKIN_COVERAGE
    torso = rig.layers[_index(rig, "torso")].texture
    blue = torso[..., 3] == 255
    assert not ops.skin_mask(torso[..., :3], skin)[blue].mean() > 0.01
    # A sleeve layer that also holds bare arm: top half skin, bottom half cloth.
    tex = torso.copy()
    tex[: tex.shape[0] // 2, :, :3] = (255, 226, 208)
    mask = ops.skin_mask(tex[..., :3], skin)
    out = ops.finish(tex, ops.hsv_shift(tex[..., :3], hue=120), mask)
    top, bottom = slice(0, tex.shape[0] // 2), slice(tex.shape[0] // 2, None)
    assert np.array_equal(out[top], tex[top])
    assert (out[bottom][..., :3] != tex[bottom][..., :3]).any(axis=-1)[tex[bottom][..., 3] == 255].mean() > 0.9


# ------------------------------------------------------------------ selection


def test_select_by_id_name_class_and_subclass(rig):
    ids = lambda sel: [rig.layers[i].id for i in select_layers(rig, sel)]  # noqa: E731
    assert ids(["torso"]) == ["neck", "torso"]  # the layer named torso and the class torso
    assert ids(["torso/garment"]) == ["torso"]
    assert ids(["eyes/iris_l", "iris_r"]) == ["iris_r", "iris_l"]
    assert set(ids(["hair"])) == {"hair_back", "hair_side_r", "hair_side_l", "hair_front"}
    with pytest.raises(UserError, match="no layer with this id or name"):
        select_layers(rig, ["sleeve"])
    with pytest.raises(UserError, match="no layer of .* belongs to this taxonomy class"):
        select_layers(rig, ["head_accessory/hat"])


# ------------------------------------------------------------------ CLI + verification


def test_cli_hsv_keeps_rig_and_untouched_pngs(src, rig, tmp_path, capsys):
    out = tmp_path / "green.bunraku"
    assert _edit([src, "-o", out, "--layer", "torso/garment", "--layer", "skirt", "--hue", "120",
                  "--saturation", "0.8"]) == 0
    stdout = capsys.readouterr().out
    nv = sum(l.mesh.vertex_count for l in rig.layers)
    nt = sum(l.mesh.triangle_count for l in rig.layers)
    nf = sum(t.keys.size for t in rig.tracks)
    assert f"{len(rig.layers)} layers, {nv} vertices, {nt} triangles, {nf} displacement frames" in stdout
    rep = verify_edit(src, out, {"torso", "skirt"})
    assert (rep.layers, rep.vertices, rep.triangles, rep.frames) == (len(rig.layers), nv, nt, nf)
    assert sorted(rep.changed) == ["skirt", "torso"]
    pa, pb = texture_paths(src), texture_paths(out)
    for i, l in enumerate(rig.layers):
        if l.id in ("torso", "skirt"):
            assert pb[i] != pa[i] and pb[i].startswith(f"textures/{i:04d}-")
        else:
            assert pb[i] == pa[i] and (src / pa[i]).read_bytes() == (out / pb[i]).read_bytes()
    assert (src / "rig.bin").read_bytes() == (out / "rig.bin").read_bytes()
    assert sorted(p.name for p in (out / "textures").iterdir()) == sorted(p.split("/")[1] for p in pb)
    # Deterministic: the same edit again writes the same files.
    out2 = tmp_path / "again.bunraku"
    assert _edit([src, "-o", out2, "--layer", "torso/garment", "--layer", "skirt", "--hue", "120",
                  "--saturation", "0.8"]) == 0
    for p in pb:
        assert (out / p).read_bytes() == (out2 / p).read_bytes()


def test_cli_map_color_and_replace(src, rig, tmp_path, capsys):
    out = tmp_path / "blue-ribbon.bunraku"
    assert _edit([src, "-o", out, "--layer", "ribbon", "--map-color", "#dc3246", "50,160,220",
                  "--tolerance", "10"]) == 0
    i = _index(rig, "ribbon")
    after = load(out).layers[i].texture
    assert np.array_equal(after[..., 3], rig.layers[i].texture[..., 3])
    assert (after[..., 2].astype(int) - rig.layers[i].texture[..., 2] > 100).sum() > 1000
    assert "edited 1 of 1 selected layers (ribbon)" in capsys.readouterr().out

    j = _index(rig, "skirt")
    h, w = rig.layers[j].texture.shape[:2]
    img = tmp_path / "pattern.png"
    stripes = np.zeros((h, w, 3), np.uint8)
    stripes[::4] = (200, 30, 30)
    Image.fromarray(stripes).save(img)
    out = tmp_path / "striped.bunraku"
    assert _edit([src, "-o", out, "--layer", "skirt", "--replace", img]) == 0
    tex = load(out).layers[j].texture
    assert np.array_equal(tex[..., :3], stripes) and np.array_equal(tex[..., 3], rig.layers[j].texture[..., 3])

    small = tmp_path / "small.png"
    Image.fromarray(stripes[: h // 2, : w // 2]).save(small)
    bad = tmp_path / "bad.bunraku"
    assert _edit([src, "-o", bad, "--layer", "skirt", "--replace", small]) == 2
    _one_line_error(capsys, f"{w // 2}x{h // 2}", f"{w}x{h}", "--fit")
    assert not bad.exists()
    assert _edit([src, "-o", bad, "--layer", "skirt", "--replace", small, "--fit"]) == 0
    assert load(bad).layers[j].texture.shape == rig.layers[j].texture.shape


def test_cli_protect_skin_keeps_skin_pixels(src, rig, tmp_path, capsys):
    out = tmp_path / "skin.bunraku"
    assert _edit([src, "-o", out, "--layer", "face", "--layer", "torso", "--hue", "90", "--protect-skin"]) == 0
    assert "skin pixels protected" in capsys.readouterr().out
    after = load(out)
    face_a, face_b = rig.layers[_index(rig, "face")].texture, after.layers[_index(rig, "face")].texture
    opaque = face_a[..., 3] == 255
    assert (face_a[opaque] == face_b[opaque]).all(axis=-1).mean() >= ops.SKIN_COVERAGE
    assert not np.array_equal(rig.layers[_index(rig, "torso")].texture, after.layers[_index(rig, "torso")].texture)


def test_cli_errors_are_one_line_exit_2(src, tmp_path, capsys):
    out = tmp_path / "o.bunraku"
    assert _edit([src, "-o", out, "--layer", "sleeve", "--hue", "10"]) == 2
    _one_line_error(capsys, "'sleeve'", "no layer with this id or name")
    assert _edit([src, "-o", out, "--layer", "lower_body/leg_l", "--layer", "head_accessory/hat", "--hue", "10"]) == 2
    _one_line_error(capsys, "head_accessory/hat", "taxonomy class")
    assert _edit([src, "-o", out, "--layer", "torso"]) == 2
    _one_line_error(capsys, "give exactly one edit")
    assert _edit([src, "-o", out, "--layer", "torso", "--hue", "10", "--map-color", "#000000", "#ffffff"]) == 2
    _one_line_error(capsys, "got hsv, map")
    assert _edit([src, "-o", out, "--layer", "ribbon", "--map-color", "#00ff00", "#ffffff", "--tolerance", "1"]) == 2
    _one_line_error(capsys, "no visible pixel")
    assert _edit([src, "-o", out, "--layer", "torso", "--map-color", "green", "#ffffff"]) == 2
    _one_line_error(capsys, "--map-color FROM 'green'")
    assert _edit([src, "-o", out, "--layer", "torso", "--value", "-1"]) == 2
    _one_line_error(capsys, "--saturation/--value")
    assert _edit([src, "-o", out, "--layer", "torso", "--replace", tmp_path / "nope.png"]) == 2
    _one_line_error(capsys, "nope.png: no such image")
    assert not out.exists()
    out.mkdir()
    assert _edit([src, "-o", out, "--layer", "torso", "--hue", "10"]) == 2
    _one_line_error(capsys, "already exists")
    assert _edit([src, "-o", out, "--layer", "torso", "--hue", "10", "--force"]) == 0
    assert _edit([tmp_path / "missing.bunraku", "-o", tmp_path / "x", "--layer", "torso", "--hue", "1"]) == 2
    _one_line_error(capsys, "missing.bunraku")


def _edited(src, rig, layer_id="torso"):
    i = _index(rig, layer_id)
    tex = ops.finish(rig.layers[i].texture, ops.hsv_shift(rig.layers[i].texture[..., :3], hue=60))
    return i, edited_files(src, rig, {i: tex})


def test_verify_passes_a_clean_edit(src, rig, tmp_path):
    i, files = _edited(src, rig)
    rep = verify_edit(src, write_tree(files, tmp_path / "ok.bunraku"), {"torso"})
    assert rep.changed == ["torso"] and rep.frames == sum(t.keys.size for t in rig.tracks)


def test_verify_catches_changed_alpha(src, rig, tmp_path):
    i, files = _edited(src, rig)
    path = texture_paths(src)[i]
    tex = rig.layers[i].texture.copy()
    tex[tex.shape[0] // 2, tex.shape[1] // 2, 3] ^= 1
    files = {k: v for k, v in files.items() if not k.startswith(f"textures/{i:04d}")}
    files[path] = encode_png(tex)
    doc = files["rig.json"].decode()
    files["rig.json"] = doc.replace(texture_paths_from(doc)[i], path).encode()
    bad = write_tree(files, tmp_path / "alpha.bunraku")
    with pytest.raises(EditVerificationError, match=r"alpha differs in 1 pixels"):
        verify_edit(src, bad, {"torso"})


def texture_paths_from(doc: str) -> list[str]:
    import json

    return [l["texture"] for l in json.loads(doc)["layers"]]


def test_verify_catches_moved_vertex_and_displacement_frame(src, rig, tmp_path):
    i = _index(rig, "torso")
    moved = load(src)
    moved.layers[i].mesh.vertices[0, 0] += np.float32(1e-6)
    t = next(k for k, t in enumerate(moved.tracks) if t.layer == "torso" and t.keys.size > 1)
    moved.tracks[t].offsets[1, 0, 1] += np.float32(1e-6)
    files = rig_to_files(moved, texture_paths=texture_paths(src))
    for p in texture_paths(src):
        files[p] = (src / p).read_bytes()
    bad = write_tree(files, tmp_path / "moved.bunraku")
    with pytest.raises(EditVerificationError) as e:
        verify_edit(src, bad, {"torso"})
    assert "2 differences" in str(e.value)
    assert "mesh.vertices: not byte-identical" in str(e.value)
    assert "displacement frames [1] not byte-identical" in str(e.value)


def test_verify_catches_untouched_texture_and_parameter_change(src, rig, tmp_path):
    i, files = _edited(src, rig)
    j = _index(rig, "skirt")
    files[texture_paths(src)[j]] = encode_png(ops.finish(rig.layers[j].texture, ops.hsv_shift(
        rig.layers[j].texture[..., :3], hue=30)))
    files["rig.json"] = files["rig.json"].replace(b'"name": "', b'"name": "x', 1)
    bad = write_tree(files, tmp_path / "stray.bunraku")
    with pytest.raises(EditVerificationError) as e:
        verify_edit(src, bad, {"torso"})
    probs = e.value.problems
    assert len(probs) == 4 and "4 differences" in str(e.value)
    assert any(p.startswith("parameter ") and p.endswith("changed") for p in probs)
    assert any("not edited, but its texture file changed" in p for p in probs)
    assert any("outside the edit changed: ['skirt']" in p for p in probs)
    assert any(p.startswith("rig.json: fields other than texture paths changed (parameters)") for p in probs)


def test_only_what_rig_json_names_is_carried_and_verify_catches_strays(src, rig, tmp_path):
    copy = tmp_path / "src.bunraku"
    shutil.copytree(src, copy)
    (copy / "NOTES.txt").write_text("artist notes")
    i, files = _edited(copy, rig)
    assert "NOTES.txt" not in files  # not part of the rig
    files["NOTES.txt"] = b"a stray file"
    bad = write_tree(files, tmp_path / "notes.bunraku")
    with pytest.raises(EditVerificationError, match="files rig.json does not name"):
        verify_edit(copy, bad, {"torso"})


def test_preview_sheet(src, rig, tmp_path, capsys):
    poses = choose_poses(rig, {"hair_back"})
    assert len(poses) == 3 and all(len(p) == 1 for p in poses)
    hair_params = {t.parameter for t in rig.tracks if t.layer == "hair_back"}
    assert next(iter(poses[0])) in hair_params
    out, sheet = tmp_path / "p.bunraku", tmp_path / "sheet.png"
    try:
        code = _edit([src, "-o", out, "--layer", "hair", "--hue", "200", "--preview", sheet, "--preview-size", "96"])
    except Exception as e:  # no EGL/OpenGL on this machine
        pytest.skip(f"rendering unavailable: {e}")
    assert code == 0
    img = np.asarray(Image.open(sheet).convert("RGB")).astype(int)
    h = img.shape[0]
    top, bottom = img[18: 18 + 96], img[18 + 100: 18 + 196]
    assert h == 18 + 2 * 100
    assert np.abs(top - bottom).max() > 100  # the hair changed colour
    assert np.abs(top - bottom).mean() < 60  # the rest did not


def test_cli_refuses_to_write_an_edit_that_fails_verification(src, tmp_path, capsys, monkeypatch):
    import bunraku.edit.write as cmd  # the CLI imports edited_files from here when it runs

    real = cmd.edited_files

    def corrupting(source, rig, textures):
        files = real(source, rig, textures)
        files["rig.json"] = files["rig.json"].replace(b'"default": 0.0', b'"default": 0.5', 1)
        return files

    monkeypatch.setattr(cmd, "edited_files", corrupting)
    out = tmp_path / "never.bunraku"
    assert _edit([src, "-o", out, "--layer", "torso", "--hue", "10"]) == 2
    _one_line_error(capsys, "edit verification", "differences", "parameter")
    assert not out.exists()
