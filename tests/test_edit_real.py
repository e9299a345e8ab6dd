"""``bunraku edit`` on a real rig: Live2D's Hiyori sample (Cubism 3) imported by
``bunraku.corpus``, so the edit meets hundreds of layers and tracks."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from bunraku.cli import main
from bunraku.edit import EditVerificationError, verify_edit
from bunraku.fsio import write_tree
from bunraku.rig import load, save
from bunraku.rig.bundle import rig_to_files, texture_paths

MODEL = "Hiyori/Hiyori.model3.json"


@pytest.fixture(scope="module")
def hiyori(samples_dir, tmp_path_factory):
    corpus = pytest.importorskip("bunraku.corpus", reason="the corpus importer is not available")
    from bunraku.corpus.convert import to_rig

    model = samples_dir / MODEL
    if not model.is_file():
        pytest.skip(f"{model} is absent")
    rig, _ = to_rig(corpus.load_source(model), max_size=256)
    return save(rig, tmp_path_factory.mktemp("hiyori") / "hiyori.bunraku")


def test_hsv_on_a_class_keeps_every_frame(hiyori, tmp_path, capsys):
    rig = load(hiyori)
    hair = [l.id for l in rig.layers if l.cls.startswith("hair/")]
    assert len(hair) > 3
    out = tmp_path / "hair.bunraku"
    assert main(["edit", str(hiyori), "-o", str(out), "--layer", "hair", "--hue", "150", "--value", "0.9"]) == 0
    text = capsys.readouterr().out
    rep = verify_edit(hiyori, out, set(hair))
    assert rep.layers == len(rig.layers) > 100
    assert rep.frames == sum(t.keys.size for t in rig.tracks) > 1000
    assert rep.vertices == sum(l.mesh.vertex_count for l in rig.layers)
    assert f"{rep.layers} layers, {rep.vertices} vertices, {rep.triangles} triangles, {rep.frames}" in text
    assert set(rep.changed) <= set(hair) and len(rep.changed) >= len(hair) - 1
    after = load(out)
    for a, b in zip(rig.layers, after.layers):
        assert np.array_equal(a.texture[..., 3], b.texture[..., 3])


def test_map_color_and_replace_fit_on_real_layers(hiyori, tmp_path):
    rig = load(hiyori)
    i = max(range(len(rig.layers)), key=lambda k: int((rig.layers[k].texture[..., 3] == 255).sum()))
    layer = rig.layers[i]
    opaque = layer.texture[layer.texture[..., 3] == 255][:, :3]
    colours, counts = np.unique(opaque, axis=0, return_counts=True)
    common = colours[np.argmax(counts)]
    out = tmp_path / "map.bunraku"
    hexcol = "#" + bytes(common.tolist()).hex()
    assert main(["edit", str(hiyori), "-o", str(out), "--layer", layer.id,
                 "--map-color", hexcol, "#20c040", "--tolerance", "8"]) == 0
    assert verify_edit(hiyori, out, {layer.id}).changed == [layer.id]

    img = tmp_path / "noise.png"
    Image.fromarray(np.random.default_rng(1).integers(0, 256, (50, 70, 3), dtype=np.uint8)).save(img)
    out = tmp_path / "fit.bunraku"
    assert main(["edit", str(hiyori), "-o", str(out), "--layer", layer.id, "--replace", str(img)]) == 2
    assert main(["edit", str(hiyori), "-o", str(out), "--layer", layer.id, "--replace", str(img), "--fit"]) == 0
    after = load(out).layers[i].texture
    assert after.shape == layer.texture.shape and np.array_equal(after[..., 3], layer.texture[..., 3])


def test_corrupted_frame_in_real_rig_is_caught(hiyori, tmp_path):
    rig = load(hiyori)
    k = max(range(len(rig.tracks)), key=lambda j: rig.tracks[j].keys.size)
    rig.tracks[k].offsets[-1] *= np.float32(1.0001)
    files = rig_to_files(rig, texture_paths=texture_paths(hiyori))
    for p in texture_paths(hiyori):
        files[p] = (hiyori / p).read_bytes()
    bad = write_tree(files, tmp_path / "bad.bunraku")
    with pytest.raises(EditVerificationError, match=rf"displacement frames \[{rig.tracks[k].keys.size - 1}\]"):
        verify_edit(hiyori, bad, set())
