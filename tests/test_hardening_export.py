"""Exporters refuse, in one line and with exit code 2, what a loadable rig holds but the
target format cannot; legitimate inputs that used to crash now export.

Each rig is the built-in example edited in Python, saved as a real bundle and exported
through the real CLI (or, for what a bundle cannot carry, passed to the library).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil

import numpy as np
import pytest
from psd_tools import PSDImage

from bunraku.cli import main
from bunraku.cubism.core import CubismModel
from bunraku.errors import UserError
from bunraku.example import example_bundle_path
from bunraku.export import psd as psd_mod
from bunraku.export.cubism import cubism_files
from bunraku.export.inochi2d import MAX_BINDING_VALUES, inp_bytes, read_inp
from bunraku.export.plan import MAX_KEYFORM_FLOATS, MAX_LAYER_PARAMETERS
from bunraku.rig import BundleError, Canvas, Mesh, Parameter, Track, load, save


@pytest.fixture(scope="module")
def example():
    return load(example_bundle_path())


@pytest.fixture
def rig(example):
    return copy.deepcopy(example)


def _bundle(rig, tmp_path, name="r"):
    return str(save(rig, tmp_path / f"{name}.bunraku"))


def _refused(capsys, argv, *words):
    """Run the CLI; assert exit 2, nothing on stdout, one `bunraku: error:` line that
    holds every one of ``words``; return the line."""
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == 2, (rc, cap.err)
    assert cap.out == ""
    assert cap.err.startswith("bunraku: error: ") and cap.err.count("\n") == 1, cap.err
    for w in words:
        assert w in cap.err, cap.err
    return cap.err


def _export(bundle, fmt, out):
    return ["export", bundle, "--to", fmt, "-o", str(out)]


def _refused_by_both(capsys, rig, tmp_path, fmt, *words):
    """Refused twice over: the exporter refuses the Rig itself (a library caller can hand
    it one the bundle writer never saw) in one line holding ``words``, writing nothing;
    and through the CLI, the bundle writer refuses to save it or, if it saves, the
    export command refuses it."""
    from bunraku.export import export

    lib = tmp_path / "lib"
    with pytest.raises(UserError) as e:
        export(rig, fmt, lib, name="r")
    assert "\n" not in str(e.value)
    for w in words:
        assert w in str(e.value), str(e.value)
    assert not lib.exists() or not any(lib.iterdir())
    try:
        bundle = _bundle(rig, tmp_path)
    except BundleError:
        return
    _refused(capsys, _export(bundle, fmt, tmp_path / "out"), *words)
    assert not (tmp_path / "out").exists()


def _set_layer(rig, i, **changes):
    rig.layers[i] = dataclasses.replace(rig.layers[i], **changes)


def _set_param(rig, i, **changes):
    rig.parameters[i] = dataclasses.replace(rig.parameters[i], **changes)


def _first_layers(rig, n):
    """Keep the first ``n`` layers (and their tracks): smaller, faster exports."""
    rig.layers[:] = rig.layers[:n]
    rig.tracks[:] = [t for t in rig.tracks if t.layer in {l.id for l in rig.layers}]


# -- numbers a format cannot hold -------------------------------------------------------


@pytest.mark.parametrize("fmt", ["cubism", "inochi2d"])
def test_vertex_beyond_float32_coordinates(rig, tmp_path, capsys, fmt):
    l = rig.layers[3]
    v = l.mesh.vertices.copy()
    v[0, 0] = 3e38
    _set_layer(rig, 3, mesh=Mesh(v, l.mesh.triangles, l.mesh.uvs))
    _refused_by_both(capsys, rig, tmp_path, fmt, f"layer {l.id!r}", "px")


@pytest.mark.parametrize("fmt", ["cubism", "inochi2d"])
def test_offsets_that_sum_past_float32(rig, tmp_path, capsys, fmt):
    """Each track's offset is a finite float32; their sum over the face's tracks is not."""
    for t in rig.tracks:
        if t.layer == "face":
            t.offsets[:] = 0
            t.offsets[-1, 0, 0] = 3e38
    _refused_by_both(capsys, rig, tmp_path, fmt, "layer 'face'", "track")


def test_layer_without_vertices(rig, tmp_path, capsys):
    l = rig.layers[3]
    _set_layer(rig, 3, mesh=Mesh(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 2))))
    rig.tracks[:] = [t for t in rig.tracks if t.layer != l.id]
    _refused(capsys, _export(_bundle(rig, tmp_path), "cubism", tmp_path / "out"),
             f"layer {l.id!r}", "0 vertices")


def test_uvs_aliasing_vertices(rig, tmp_path, capsys):
    """The uvs accessor of a layer pointing at its vertices: frame units, not 0..1."""
    b = tmp_path / "r.bunraku"
    save(rig, b)
    doc = json.loads((b / "rig.json").read_text())
    mesh = doc["layers"][3]["mesh"]
    mesh["uvs"] = mesh["vertices"]
    (b / "rig.json").write_text(json.dumps(doc))
    _refused(capsys, _export(str(b), "cubism", tmp_path / "out"), "layers[3].mesh.uvs")  # the reader refuses it


@pytest.mark.parametrize("fmt", ["cubism", "inochi2d"])
@pytest.mark.parametrize("lo,hi,word", [(-1e308, 1e308, "beyond float32"),
                                        (-3e38, 3e38, "wider than float32"),
                                        (1.0, 1.00000001, "empty in float32")])
def test_parameter_ranges_float32_cannot_hold(rig, tmp_path, capsys, fmt, lo, hi, word):
    _set_param(rig, 7, min=lo, default=lo, max=hi)
    _refused_by_both(capsys, rig, tmp_path, fmt, "parameter 'ParamMouthOpenY'", word)


def test_parameter_range_not_exact_in_float32_exports(rig, tmp_path, capsys):
    """A range end of 0.1 against a key of 0.1 (float32 in the bundle) used to make a
    second, equal key and a MocInvalid traceback; now it exports and the Core loads it."""
    _set_param(rig, 7, min=0.1, default=0.1, max=1.0)
    for t in rig.tracks:
        if t.parameter == "ParamMouthOpenY":
            t.keys[:] = np.linspace(0.1, 1.0, t.keys.size)
    out = tmp_path / "out"
    assert main(_export(_bundle(rig, tmp_path), "cubism", out)) == 0
    capsys.readouterr()
    assert CubismModel.from_file(out / "r.moc3").drawable_count == len(rig.layers)


def test_canvas_beyond_float32(rig):
    """The bundle reader refuses such canvases too; library callers pass a Rig directly."""
    for side in (2**31, 10**30):
        rig.canvas = Canvas(side, 640)
        for build in (lambda: cubism_files(rig, "x"), lambda: inp_bytes(rig)):
            with pytest.raises(UserError, match="canvas.width: .* above .*16777216"):
                build()
    rig.canvas = Canvas(480.5, 640)
    with pytest.raises(UserError, match="not a whole positive number"):
        inp_bytes(rig)


def test_keyform_grid_budget(rig, tmp_path, capsys):
    """Three opacity parameters of 60 keys on one layer ask for a 216,000-keyform grid
    (gigabytes); refused before any of it is allocated."""
    l = rig.layers[3]
    n = 60
    for j in range(3):
        rig.parameters.append(Parameter(f"ParamFade{j}", 0, 0, 1))
        rig.tracks.append(Track(l.id, f"ParamFade{j}", np.linspace(0, 1, n),
                                np.zeros((n, l.mesh.vertex_count, 2)), opacity=np.linspace(0, 1, n)))
    err = _refused(capsys, _export(_bundle(rig, tmp_path), "cubism", tmp_path / "out"),
                   f"layer {l.id!r}", "216,000-keyform")
    assert f"{MAX_KEYFORM_FLOATS:,}" in err


# -- ids and names ---------------------------------------------------------------------


def test_nul_in_parameter_ids(rig, tmp_path, capsys):
    """Cubism ids are NUL-terminated: 'ParamAngleX\\0a' and 'ParamAngleX\\0b' collide."""
    rename = {"ParamAngleX": "ParamAngleX\0a", "ParamAngleY": "ParamAngleX\0b"}
    rig.parameters[:] = [dataclasses.replace(p, id=rename.get(p.id, p.id)) for p in rig.parameters]
    rig.tracks[:] = [dataclasses.replace(t, parameter=rename.get(t.parameter, t.parameter))
                     for t in rig.tracks]
    _refused(capsys, _export(_bundle(rig, tmp_path), "cubism", tmp_path / "out"),
             "parameter 'ParamAngleX\\x00a'", "NUL")


def test_lone_surrogates(rig, tmp_path, capsys):
    """JSON escapes can smuggle a lone surrogate into a name; no writer can encode it."""
    _set_layer(rig, 2, part="x\udc80y")
    for build in (lambda: cubism_files(rig, "x"), lambda: psd_mod.build_psd(rig),
                  lambda: inp_bytes(rig)):
        with pytest.raises(UserError, match="layer 'leg_l': part holds '\\\\udc80', a lone surrogate"):
            build()
    b = tmp_path / "r.bunraku"
    shutil.copytree(example_bundle_path(), b)
    doc = json.loads((b / "rig.json").read_text())
    doc["layers"][2]["part"] = "x\udc80y"
    (b / "rig.json").write_text(json.dumps(doc))  # ASCII, with the \udc80 escape
    for fmt in ("cubism", "psd"):
        _refused(capsys, _export(str(b), fmt, tmp_path / fmt))


def test_psd_long_names_refused(rig, tmp_path, capsys):
    _set_layer(rig, 0, name="N" * 5000)
    _refused(capsys, _export(_bundle(rig, tmp_path), "psd", tmp_path / "out"),
             "layer 'hair_back'", "5000 characters", "255")


def test_psd_names_outside_mac_roman(rig, tmp_path, capsys):
    """Japanese layer and group names used to crash the legacy (Mac Roman) name field;
    they now go through the Unicode name block and read back unchanged."""
    _first_layers(rig, 4)
    for i in range(len(rig.layers)):
        _set_layer(rig, i, name=f"顔{i}", part="部/品" if i % 2 else "")
    out = tmp_path / "out"
    assert main(_export(_bundle(rig, tmp_path), "psd", out)) == 0
    capsys.readouterr()
    psd = PSDImage.open(out / "r.psd")
    assert [l.name for l in psd.descendants() if l.kind == "pixel"] == [f"顔{i}" for i in range(len(rig.layers))]
    assert {l.name for l in psd.descendants() if l.kind == "group"} == {"部", "品"}


# -- PSD limits ------------------------------------------------------------------------


def test_psd_box_beyond_int32(rig, tmp_path, capsys):
    l = rig.layers[3]
    _set_layer(rig, 3, box=(2**40, -(2**40), l.box[2], l.box[3]))
    _refused_by_both(capsys, rig, tmp_path, "psd", "layer 'neck'", "2147483647")


def test_psd_canvas_limits(rig, tmp_path, capsys):
    rig.canvas = Canvas(40000, 10)  # few pixels, but wider than any PSD
    _refused_by_both(capsys, rig, tmp_path, "psd", "canvas.width", "30000")
    for w, h in ((3073, 4096), (10**30, 640), (2**31, 2**31), (10**400, 640), (float("nan"), 640)):
        rig.canvas = Canvas(w, h)
        with pytest.raises(UserError, match="canvas"):
            psd_mod.check_rig(rig)  # checked without allocating the canvas


def test_psd_integral_float_canvas(rig, tmp_path):
    _first_layers(rig, 2)
    rig.canvas = Canvas(480.0, 640.0)
    path = psd_mod.export_psd(rig, tmp_path / "out" / "x.psd")
    assert PSDImage.open(path).size == (480, 640)


# -- arguments -------------------------------------------------------------------------


@pytest.mark.parametrize("args,words", [
    (["--verify", "-5"], ["--verify -5", "0 to", "skips"]),
    (["--verify", "1000000000"], ["--verify 1000000000"]),
    (["--max-atlases", "-1"], ["--max-atlases -1"]),
    (["--max-atlases", "0"], ["--max-atlases 0"]),
])
def test_bad_arguments_before_reading(tmp_path, capsys, args, words):
    """Checked before the bundle is read: the bundle here does not even exist."""
    _refused(capsys, _export(str(tmp_path / "none.bunraku"), "cubism", tmp_path / "out") + args,
             *words)


def test_valid_edge_cases_still_export(rig, tmp_path, capsys):
    """No parameters, 1x1 textures, very long and NUL-holding names: all representable."""
    rig.parameters[:] = []
    rig.tracks[:] = []
    for i, l in enumerate(rig.layers):
        x, y, _, _ = l.box
        _set_layer(rig, i, texture=np.full((1, 1, 4), 255, np.uint8), box=(x, y, 1, 1),
                   name="n\0" + "m" * 3000)
    b = _bundle(rig, tmp_path)
    for fmt in ("cubism", "inochi2d"):
        assert main(_export(b, fmt, tmp_path / fmt)) == 0, capsys.readouterr().err
    assert read_inp((tmp_path / "inochi2d" / "r.inp").read_bytes()).parts
    capsys.readouterr()


def test_output_paths_the_os_refuses(tmp_path, capsys):
    """A model name too long for a file name, an OUT_DIR under a file: one line each."""
    bundle = str(example_bundle_path())
    _refused(capsys, _export(bundle, "cubism", tmp_path / "o") + ["--name", "a" * 300],
             "--name", "300 characters")
    (tmp_path / "afile").write_bytes(b"")
    for fmt in ("cubism", "inochi2d", "psd"):
        _refused(capsys, _export(bundle, fmt, tmp_path / "afile" / "x"), "cannot write")


def test_empty_texture_inochi2d(rig):
    """A 0x0 texture passes validate (a Rig built in code); no PNG can hold it."""
    _set_layer(rig, 3, texture=np.zeros((0, 0, 4), np.uint8), box=(5, 5, 0, 0))
    with pytest.raises(UserError, match="layer 'neck': texture is 0x0 pixels"):
        inp_bytes(rig)


@pytest.mark.parametrize("fmt", ["cubism", "inochi2d"])
def test_opacity_track_outside_unit_range(rig, tmp_path, capsys, fmt):
    """Used to export with exit 0 and a fade 0.46 off the runtime's (measured by
    --verify): the formats interpolate values clipped at each key."""
    t = rig.tracks[0]
    rig.tracks[0] = dataclasses.replace(t, opacity=np.array([-5, 0.5, 7.0], np.float32))
    _refused(capsys, _export(_bundle(rig, tmp_path), fmt, tmp_path / "out"),
             f"layer {t.layer!r}, parameter {t.parameter!r}: opacity -5", "[0, 1]")


def test_keys_closer_than_the_core_resolves(rig, tmp_path, capsys):
    """Keys 1e-45 apart used to export with exit 0 and a 14 px error at that key (the
    Core snaps a value within 10**-decimal_places of a key to the key)."""
    t = rig.tracks[0]
    keys = np.array([-30, 0, np.nextafter(np.float32(0), np.float32(1))], np.float32)
    rig.tracks[0] = dataclasses.replace(t, keys=keys)
    _refused(capsys, _export(_bundle(rig, tmp_path), "cubism", tmp_path / "out"),
             f"layer {t.layer!r}, parameter {t.parameter!r}: keys 0 and 1.4013e-45", "closer than 1e-05")


def test_too_many_parameters_on_one_layer(rig, tmp_path, capsys):
    """Planning costs the square of a layer's parameters: 200 on one layer took minutes."""
    l = rig.layers[3]
    rng = np.random.default_rng(0)
    for j in range(MAX_LAYER_PARAMETERS + 1):
        rig.parameters.append(Parameter(f"ParamP{j}", 0, 0, 1))
        rig.tracks.append(Track(l.id, f"ParamP{j}", [0, 1], rng.normal(0, 0.01, (2, l.mesh.vertex_count, 2))))
    _refused(capsys, _export(_bundle(rig, tmp_path), "cubism", tmp_path / "out"),
             f"layer {l.id!r}: moved by", f"above the exporter's {MAX_LAYER_PARAMETERS}")


def test_inochi2d_binding_budget(rig, tmp_path, capsys):
    """One parameter whose 25 tracks have 120 distinct keys each: every binding holds
    all 3,000 axis points (about 10 M numbers, a gigabyte of JSON to build)."""
    rig.parameters.append(Parameter("ParamSweep", 0, 0, 1))
    k = 120
    for i, l in enumerate(rig.layers):
        keys = np.sort(np.random.default_rng(i).uniform(0, 1, k)).astype(np.float32)
        rig.tracks.append(Track(l.id, "ParamSweep", np.unique(keys),
                                np.full((np.unique(keys).size, l.mesh.vertex_count, 2), 0.01)))
    _refused(capsys, _export(_bundle(rig, tmp_path), "inochi2d", tmp_path / "out"),
             "parameter bindings would hold", f"{MAX_BINDING_VALUES:,}")


def test_large_draw_orders(rig, tmp_path, capsys):
    """A draw-order track reaching ±2 M: a keyform draw order of 3932021.9 is stored as
    3932022.0 in float32, past the draw-order group's maximum (MocInvalid traceback).
    Legitimate: it now exports and the Core loads it."""
    _first_layers(rig, 3)
    t = rig.tracks[0]
    rig.tracks[0] = dataclasses.replace(
        t, draw_order=np.array([1740289.7, 1263414.2, -1989046.0], np.float32))
    out = tmp_path / "out"
    assert main(_export(_bundle(rig, tmp_path), "cubism", out)) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert CubismModel.from_file(out / "r.moc3").drawable_count == 3
