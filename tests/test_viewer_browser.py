"""The viewer page in a real browser (Debian's Chromium via Playwright, WebGL2 on
SwiftShader): pose.js against pose.py, the canvas and the PNG snapshot against the offline
renderer, every control, keyboard use, a narrow window, and the error page for missing or
corrupt bundles."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bunraku.example import example_bundle_path
from bunraku.render import Renderer
from bunraku.render.compare import psnr
from bunraku.render.textures import downsample2, premultiply
from bunraku.rig import Poser, Rig, load, save
from bunraku.testing import pose_paths_rig
from bunraku.viewer.browser import CHROMIUM, launch, open_viewer, pixels
from bunraku.viewer.server import running

pytestmark = pytest.mark.browser

MIN_PSNR = 35.0  # dB: the viewer's bar against the offline renderer (docs/viewer.md)
POSE_TOL = 1e-5  # frame units


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent: `make bootstrap-test` (scripts/bootstrap.sh --test) installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = launch(p, tmp_path_factory.mktemp("chromium-profile"), viewport={"width": 720, "height": 520},
                     accept_downloads=True)
        yield ctx
        ctx.close()


@pytest.fixture(scope="module")
def example():
    with running(example_bundle_path()) as server:
        yield server, load(example_bundle_path())


@pytest.fixture
def page_errors():
    return []


def viewer(browser, url, errors):
    return open_viewer(browser, url, errors)


def canvas(page) -> np.ndarray:
    return pixels(page.evaluate("window.bunraku.readCanvas()"))


def values(page) -> dict[str, float]:
    return page.evaluate("window.bunraku.values()")


def random_values(rig: Rig, rng, n: int) -> list[dict[str, float]]:
    """Values across and beyond each range (clamping), partial dicts, and exact keys."""
    out = []
    for _ in range(n):
        v = {}
        for p in rig.parameters:
            if rng.random() < 0.8:
                span = p.max - p.min
                v[p.id] = float(rng.uniform(p.min - 0.3 * span, p.max + 0.3 * span))
        out.append(v)
    exact = sorted({(t.parameter, float(k)) for t in rig.tracks for k in t.keys})
    for i in rng.permutation(len(exact))[:12]:
        out.append({exact[i][0]: exact[i][1]})
    return out


def assert_pose_equal(page, rig: Rig, vals: list[dict[str, float]]):
    js = page.evaluate(
        """(vals) => vals.map((v) => { const p = window.bunraku.viewer.poser.pose(v);
             return [Array.from(p.vertices), Array.from(p.opacity), Array.from(p.order)]; })""",
        vals,
    )
    poser = Poser(rig)
    worst = 0.0
    for v, (verts, opacity, order) in zip(vals, js):
        p = poser(v)
        ref = np.concatenate(p.vertices).ravel()
        worst = max(worst, float(np.abs(np.array(verts) - ref).max()))
        np.testing.assert_allclose(opacity, p.opacity, atol=POSE_TOL, rtol=0)
        assert order == p.order.tolist(), v
    assert worst <= POSE_TOL, worst


def test_pose_js_matches_python(browser, example, tmp_path, page_errors):
    server, rig = example
    page, state = viewer(browser, server.url, page_errors)
    assert state == "ready"
    assert_pose_equal(page, rig, random_values(rig, np.random.default_rng(0), 40))
    page.close()
    syn = pose_paths_rig()
    save(syn, tmp_path / "syn.bunraku")
    with running(tmp_path / "syn.bunraku") as s:
        page, state = viewer(browser, s.url, page_errors)
        assert state == "ready"
        vals = random_values(syn, np.random.default_rng(1), 60)
        assert_pose_equal(page, load(tmp_path / "syn.bunraku"), vals)
        # opacity and draw order tracks do change what is drawn, as in the offline renderer
        page.evaluate("(v) => window.bunraku.setValues(v)", {"P1": 0.9, "P2": 0.7, "P3": 3.0})
        shot = downsample2(canvas(page).astype(np.float32) / 255)
        ref = Renderer(syn, size=max(shot.shape[:2])).render_premultiplied(values(page))
        assert psnr(shot, ref, 1.0) >= MIN_PSNR
        page.close()
    assert not page_errors


def test_sliders_canvas_and_snapshot_match_the_offline_renderer(browser, example, tmp_path, page_errors):
    server, rig = example
    page, _ = viewer(browser, server.url, page_errors)
    # move several sliders through the page, as a user would
    for pid, v in {"ParamAngleX": 17, "ParamAngleY": -12, "ParamBodyAngleZ": 6, "ParamEyeLOpen": 0.3,
                   "ParamMouthOpenY": 0.8}.items():
        page.fill(f"#param-{pid}", str(v))
    vals = values(page)
    assert vals["ParamAngleX"] == 17 and vals["ParamEyeLOpen"] == 0.3
    assert float(page.input_value("#param-ParamAngleX")) == vals["ParamAngleX"]
    shot = canvas(page)
    # the backing store is 2x the displayed size (devicePixelRatio 1 here)
    box = page.locator("#view").bounding_box()
    assert shot.shape[:2] == (2 * round(box["height"]), 2 * round(box["width"]))
    view = downsample2(shot.astype(np.float32) / 255)
    ref = Renderer(rig, size=max(view.shape[:2])).render_premultiplied(vals)
    assert psnr(view, ref, 1.0) >= MIN_PSNR

    with page.expect_download() as dl:
        page.click("#snapshot")
    path = tmp_path / "snap.png"
    dl.value.save_as(path)
    snap = np.asarray(Image.open(path).convert("RGBA"))
    ref = Renderer(rig).render(vals)
    assert snap.shape == (rig.canvas.height, rig.canvas.width, 4)
    assert psnr(premultiply(snap), premultiply(ref), 1.0) >= MIN_PSNR
    assert not page_errors
    page.close()


def wait_until(page, predicate: str, arg=None, timeout_s: float = 30.0) -> None:
    """Check ``predicate`` once an animation frame until it holds. Playwright's own
    ``wait_for_function`` polls inside the page by compiling the string with eval, which
    the viewer's CSP (script-src 'self') refuses whenever the first check is false."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(predicate, arg):
        if time.monotonic() > deadline:
            raise AssertionError(f"still false after {timeout_s} s: {predicate}")
        page.evaluate("() => new Promise((done) => requestAnimationFrame(() => done()))")

def test_every_control(browser, example, page_errors):
    server, rig = example
    page, _ = viewer(browser, server.url, page_errors)
    defaults = {p.id: p.default for p in rig.parameters}
    rest = canvas(page)
    assert rest[..., 3].max() > 0

    # keyboard on a slider, then Reset
    page.focus("#param-ParamAngleX")
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    assert values(page)["ParamAngleX"] > defaults["ParamAngleX"]
    assert not np.array_equal(canvas(page), rest)
    page.click("#reset")
    assert values(page) == pytest.approx(defaults)
    assert float(page.input_value("#param-ParamAngleX")) == defaults["ParamAngleX"]
    np.testing.assert_array_equal(canvas(page), rest)

    # overlays draw something and leave nothing behind
    page.check("#mesh")
    mesh = canvas(page)
    assert not np.array_equal(mesh, rest)
    page.uncheck("#mesh")
    np.testing.assert_array_equal(canvas(page), rest)
    page.check("#field")
    page.select_option("#field-param", "ParamAngleX")
    at_max = canvas(page)
    page.select_option("#field-end", "min")
    at_min = canvas(page)
    assert not np.array_equal(at_max, rest) and not np.array_equal(at_min, at_max)
    page.select_option("#field-param", "ParamMouthOpenY")
    assert not np.array_equal(canvas(page), at_min)
    page.focus("#param-ParamAngleY")  # the field follows the slider last touched
    assert page.input_value("#field-param") == "ParamAngleY"
    page.uncheck("#field")
    np.testing.assert_array_equal(canvas(page), rest)

    # layer visibility: one layer off matches the offline render of the rig without it
    victim = max(range(len(rig.layers)), key=lambda i: rig.layers[i].box[2] * rig.layers[i].box[3])
    lid = rig.layers[victim].id
    page.uncheck(f'#layers input[data-layer="{lid}"]')
    view = downsample2(canvas(page).astype(np.float32) / 255)
    without = Rig(rig.canvas, [l for l in rig.layers if l.id != lid], rig.parameters,
                  [t for t in rig.tracks if t.layer != lid], rig.meta)
    ref = Renderer(without, size=max(view.shape[:2])).render_premultiplied()
    assert psnr(view, ref, 1.0) >= MIN_PSNR
    page.click("#layers-none")
    assert canvas(page).max() == 0
    page.click("#layers-all")
    np.testing.assert_array_equal(canvas(page), rest)

    # look drive: a drag on the canvas moves head, body and eyes together; keys too
    box = page.locator("#view").bounding_box()
    page.mouse.move(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
    page.mouse.down()
    page.mouse.move(box["x"] + 0.9 * box["width"], box["y"] + 0.2 * box["height"], steps=3)
    page.mouse.up()
    v = values(page)
    assert v["ParamAngleX"] > 0 and v["ParamAngleY"] > 0 and v["ParamBodyAngleX"] > 0 and v["ParamAngleZ"] < 0
    page.focus("#view")
    page.keyboard.press("Home")
    assert values(page) == pytest.approx(defaults)
    page.keyboard.press("ArrowLeft")
    assert values(page)["ParamAngleX"] < 0 and values(page)["ParamBodyAngleX"] < 0
    page.click("#reset")

    # idle loop (toggled from the keyboard): values move over time, frame time is shown
    page.focus("#idle")
    page.keyboard.press("Space")
    assert page.is_checked("#idle")
    # waits on frames, not on the clock: software GL on a busy machine can be slow
    moved = "(v) => { const now = window.bunraku.values(); return now.ParamAngleX !== v.ParamAngleX && now.ParamAngleY !== v.ParamAngleY; }"
    a = values(page)
    wait_until(page, moved, a)
    b = values(page)
    wait_until(page, moved, b)
    wait_until(page, "() => Number(document.getElementById('frame-ms').textContent) > 0")
    assert float(page.text_content("#draw-ms")) > 0
    assert float(page.text_content("#load-ms")) > 0
    page.keyboard.press("Space")
    page.wait_for_timeout(100)
    c = values(page)
    page.wait_for_timeout(300)
    assert values(page) == c
    assert not page_errors
    page.close()


def test_keyboard_reaches_every_control_and_narrow_window(browser, example, page_errors):
    server, rig = example
    page, _ = viewer(browser, server.url, page_errors)
    seen = set()
    for _ in range(12 + 2 * len(rig.parameters) + len(rig.layers)):
        page.keyboard.press("Tab")
        seen.add(page.evaluate("document.activeElement.id || document.activeElement.dataset.layer || ''"))
    want = {"view", "reset", "snapshot", "idle", "mesh", "field", "field-param", "field-end", "layers-all", "layers-none"}
    want |= {f"param-{p.id}" for p in rig.parameters} | {l.id for l in rig.layers}
    assert want <= seen, want - seen

    page.set_viewport_size({"width": 380, "height": 760})
    page.wait_for_timeout(200)
    assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
    cv = page.locator("#view").bounding_box()
    panel = page.locator(".panel").bounding_box()
    assert cv["width"] > 150 and cv["x"] >= 0 and cv["x"] + cv["width"] <= 380
    assert panel["y"] >= cv["y"] + cv["height"] and panel["width"] <= 380
    page.fill("#param-ParamAngleX", "20")  # still drives the rig
    assert values(page)["ParamAngleX"] == 20
    assert not page_errors
    page.close()


def _break(bundle: Path, how: str) -> str:
    """Damage ``bundle`` one way; returns a phrase the page's message must contain."""
    doc = json.loads((bundle / "rig.json").read_text())
    if how == "no rig.json":
        (bundle / "rig.json").unlink()
        return "rig.json: bundle: file is missing"
    if how == "bad json":
        (bundle / "rig.json").write_text('{"asset": {"format": "bunraku", ')
        return "rig.json: invalid JSON"
    if how == "version":
        doc["asset"]["version"] = 99
        (bundle / "rig.json").write_text(json.dumps(doc))
        return "schema version 99 is not supported"
    if how == "truncated buffer":
        data = (bundle / "rig.bin").read_bytes()
        (bundle / "rig.bin").write_bytes(data[: len(data) // 2])
        return "rig.bin: buffer is truncated"
    if how == "index out of range":
        doc["layers"][2]["mesh"]["vertex_count"] -= 1
        doc["layers"][2]["mesh"]["vertices"]["shape"][0] -= 1
        doc["layers"][2]["mesh"]["uvs"]["shape"][0] -= 1
        (bundle / "rig.json").write_text(json.dumps(doc))
        return "layers[2].mesh.triangles: index"
    if how == "missing texture":
        (bundle / doc["layers"][3]["texture"]).unlink()
        return f"{doc['layers'][3]['texture']}: layers[3].texture: file is missing"
    if how == "corrupt texture":
        (bundle / doc["layers"][1]["texture"]).write_bytes(b"\x89PNG\r\n\x1a\nnot really")
        return "layers[1].texture: unreadable PNG"
    raise ValueError(how)


@pytest.mark.parametrize("how", ["no bundle", "no rig.json", "bad json", "version", "truncated buffer",
                                 "index out of range", "missing texture", "corrupt texture"])
def test_missing_or_corrupt_bundle_shows_a_readable_error(browser, tmp_path, how, page_errors):
    bundle = tmp_path / "b.bunraku"
    if how == "no bundle":
        want = "rig.json: bundle: file is missing"
    else:
        shutil.copytree(example_bundle_path(), bundle)
        want = _break(bundle, how)
    with running(bundle) as s:
        page, state = viewer(browser, s.url, page_errors)
        assert state == "error"
        assert page.get_attribute("body", "data-state") == "error"
        assert page.is_visible("#error") and not page.is_visible("#view")
        assert page.text_content("#error h2") == "Could not open the bundle"
        msg = page.text_content("#error-message")
        assert want in msg, msg
        assert page.get_attribute("#error", "role") == "alert"
        page.close()
    assert not page_errors


@pytest.mark.corpus
def test_a_real_imported_rig_poses_and_draws_like_python(browser, samples_dir, tmp_path, page_errors):
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    rig, _ = to_rig(load_source(find_models(samples_dir / "Hiyori")[0]), max_size=512)
    save(rig, tmp_path / "hiyori.bunraku")
    rig = load(tmp_path / "hiyori.bunraku")
    with running(tmp_path / "hiyori.bunraku") as s:
        page, state = viewer(browser, s.url, page_errors)
        assert state == "ready"
        assert_pose_equal(page, rig, random_values(rig, np.random.default_rng(2), 20))
        moved = {p.id: p.default + 0.7 * (p.max - p.default) for p in rig.parameters[:6]}
        page.evaluate("(v) => window.bunraku.setValues(v)", moved)
        view = downsample2(canvas(page).astype(np.float32) / 255)
        ref = Renderer(rig, size=max(view.shape[:2])).render_premultiplied(values(page))
        assert psnr(view, ref, 1.0) >= MIN_PSNR
        page.close()
    assert not page_errors


@pytest.mark.corpus
def test_multiply_layers_draw_as_the_offline_renderer_draws_them(browser, samples_dir, tmp_path, page_errors):
    """Mao's five multiply layers (``Layer.blend``) in WebGL2 against the moderngl
    renderer, and the same bundle written as format version 1 (modes in
    ``meta.blend_modes``, no layer masks) read by the viewer the same way."""
    import dataclasses
    import json

    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    rig, _ = to_rig(load_source(find_models(samples_dir / "Mao")[0]), max_size=512)
    assert sum(l.blend == "multiply" for l in rig.layers) == 5
    save(rig, tmp_path / "mao.bunraku")
    old = tmp_path / "mao-v1.bunraku"
    save(rig, old)
    doc = json.loads((old / "rig.json").read_text())
    doc["asset"]["version"] = 1
    doc["meta"]["blend_modes"] = {d["id"]: d.pop("blend") for d in doc["layers"] if d["blend"] != "normal"}
    for d in doc["layers"]:
        for k in ("blend", "masks", "mask_inverted"):  # version 1 has neither
            d.pop(k, None)
    (old / "rig.json").write_text(json.dumps(doc))
    bare = dataclasses.replace(rig, layers=[dataclasses.replace(l, masks=(), mask_inverted=False) for l in rig.layers])
    for bundle, want in ((tmp_path / "mao.bunraku", rig), (old, bare)):
        flat = dataclasses.replace(want, layers=[dataclasses.replace(l, blend="normal") for l in want.layers])
        with running(bundle) as s:
            page, state = viewer(browser, s.url, page_errors)
            assert state == "ready"
            view = downsample2(canvas(page).astype(np.float32) / 255)
            size = max(view.shape[:2])
            ref = Renderer(want, size=size).render_premultiplied(values(page))
            wrong = Renderer(flat, size=size).render_premultiplied(values(page))
            assert psnr(view, ref, 1.0) >= MIN_PSNR and psnr(view, ref, 1.0) > psnr(view, wrong, 1.0) + 3.0
            page.close()
    assert not page_errors


def test_layer_list_shows_where_labels_came_from(browser, tmp_path, page_errors):
    # an animated bundle records each layer's label source (bunraku animate --labels)
    rig = load(example_bundle_path())
    labels = {l.id: {"source": "pixels" if i % 2 else "both", "confidence": 0.5, "pixels": l.cls}
              for i, l in enumerate(rig.layers)}
    save(Rig(rig.canvas, rig.layers, rig.parameters, rig.tracks, {**rig.meta, "labels": labels}), tmp_path / "l.bunraku")
    with running(tmp_path / "l.bunraku") as server:
        page, _ = viewer(browser, server.url, page_errors)
        texts = page.eval_on_selector_all("#layers small", "els => els.map((e) => e.textContent)")
        assert len(texts) == len(rig.layers)
        assert sum("· pixels 0.50" in t for t in texts) == len(rig.layers) // 2
        assert sum("· both 0.50" in t for t in texts) == len(rig.layers) - len(rig.layers) // 2
        assert not page_errors
        page.close()


def _clip_box(rig: Rig, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """The rows and columns of an image of ``shape`` (the rig's aspect) that the clipped
    layers' rest boxes cover, with a margin: where a mask can change anything."""
    s = shape[1] / rig.canvas.width
    boxes = np.array([l.box for l in rig.layers if l.masks], float)
    x0, y0 = boxes[:, 0].min(), boxes[:, 1].min()
    x1, y1 = (boxes[:, 0] + boxes[:, 2]).max(), (boxes[:, 1] + boxes[:, 3]).max()
    m = 0.05 * max(rig.canvas.width, rig.canvas.height)
    return (slice(max(0, int((y0 - m) * s)), int(np.ceil((y1 + m) * s))),
            slice(max(0, int((x0 - m) * s)), int(np.ceil((x1 + m) * s))))


@pytest.mark.corpus
def test_clipping_masks_draw_as_the_offline_renderer_draws_them(browser, samples_dir, tmp_path, page_errors):
    """Mao's clipped layers (``Layer.masks``: irises inside the eye whites, five inverted
    masks, one mask layer hidden at rest) in WebGL2 against the moderngl renderer, at rest
    and with both eyes shut, on the canvas and in the snapshot; the same rig with its masks
    stripped draws measurably differently. Then the same bundle written as format version 2
    (no mask fields) loads and draws unclipped, and one that names masks is refused."""
    import dataclasses

    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    rig, _ = to_rig(load_source(find_models(samples_dir / "Mao")[0]), max_size=512)
    clipped = [l for l in rig.layers if l.masks]
    assert len(clipped) >= 10 and any(l.mask_inverted for l in clipped)
    mask_ids = {m for l in clipped for m in l.masks}
    assert any(l.opacity == 0 for l in rig.layers if l.id in mask_ids)  # clips all the same
    save(rig, tmp_path / "mao.bunraku")
    rig = load(tmp_path / "mao.bunraku")
    bare = dataclasses.replace(rig, layers=[dataclasses.replace(l, masks=(), mask_inverted=False) for l in rig.layers])
    warnings = []
    shut = {"ParamEyeLOpen": 0.0, "ParamEyeROpen": 0.0}
    with running(tmp_path / "mao.bunraku") as s:
        page, state = viewer(browser, s.url, page_errors)
        # WebGL errors (a feedback loop, an unbound sampler) reach the console, not pageerror;
        # the driver's performance notes about readPixels stalls do not count
        page.on("console", lambda m: m.type in ("warning", "error") and "Performance" not in m.text
                and warnings.append(m.text))
        assert state == "ready"
        texts = page.eval_on_selector_all("#layers small", "els => els.map((e) => e.textContent)")
        assert sum(" · clipped by " in t or " · outside " in t for t in texts) == len(clipped)
        for vals in ({}, shut):
            page.evaluate("(v) => { window.bunraku.viewer.reset(); window.bunraku.setValues(v); }", vals)
            view = downsample2(canvas(page).astype(np.float32) / 255)
            size = max(view.shape[:2])
            ref = Renderer(rig, size=size).render_premultiplied(values(page))
            wrong = Renderer(bare, size=size).render_premultiplied(values(page))
            crop = _clip_box(rig, view.shape)
            got, off = psnr(view, ref, 1.0), psnr(view[crop], wrong[crop], 1.0)
            print(f"canvas {vals or 'rest'}: {got:.1f} dB against the offline render, "
                  f"{psnr(view[crop], ref[crop], 1.0):.1f} dB around the clipped layers, {off:.1f} dB there unclipped")
            assert got >= MIN_PSNR and psnr(view[crop], ref[crop], 1.0) > off + 3.0
        snap = pixels(page.evaluate("window.bunraku.snapshotPixels()")).astype(np.float32) / 255
        ref = Renderer(rig).render_premultiplied(values(page))
        assert snap.shape == ref.shape
        print(f"snapshot, eyes shut: {psnr(snap, ref, 1.0):.1f} dB")
        assert psnr(snap, ref, 1.0) >= MIN_PSNR
        page.close()
    assert not warnings, warnings[:5]

    old = tmp_path / "mao-v2.bunraku"
    shutil.copytree(tmp_path / "mao.bunraku", old)
    doc = json.loads((old / "rig.json").read_text())
    doc["asset"]["version"] = 2
    for d in doc["layers"]:
        del d["masks"], d["mask_inverted"]
    (old / "rig.json").write_text(json.dumps(doc))
    assert not any(l.masks for l in load(old).layers)
    with running(old) as s:
        page, state = viewer(browser, s.url, page_errors)
        assert state == "ready"
        view = downsample2(canvas(page).astype(np.float32) / 255)
        ref = Renderer(bare, size=max(view.shape[:2])).render_premultiplied(values(page))
        assert psnr(view, ref, 1.0) >= MIN_PSNR
        page.close()
    doc["layers"][0]["mask_inverted"] = False
    (old / "rig.json").write_text(json.dumps(doc))
    with running(old) as s:
        page, state = viewer(browser, s.url, page_errors)
        assert state == "error"
        msg = page.text_content("#error-message")
        assert "rig.json: layers: a version 2 bundle has no layer masks (that is version 3)" in msg, msg
        page.close()
    assert not page_errors


@pytest.mark.parametrize("how", ["unknown", "itself", "twice", "inverted alone"])
def test_bad_layer_masks_show_a_readable_error(browser, tmp_path, how, page_errors):
    bundle = tmp_path / "b.bunraku"
    save(load(example_bundle_path()), bundle)  # written as version 3
    doc = json.loads((bundle / "rig.json").read_text())
    assert doc["asset"]["version"] == 3
    d = doc["layers"][2]
    d["masks"] = {"unknown": ["nope"], "itself": [d["id"]], "twice": [doc["layers"][0]["id"]] * 2,
                  "inverted alone": []}[how]
    d["mask_inverted"] = how == "inverted alone"
    want = {"unknown": '.masks: no layer "nope"', "itself": ".masks: a layer cannot clip itself",
            "twice": ".masks: a mask layer is listed twice", "inverted alone": ".mask_inverted: set without masks"}[how]
    (bundle / "rig.json").write_text(json.dumps(doc))
    with running(bundle) as s:
        page, state = viewer(browser, s.url, page_errors)
        assert state == "error"
        msg = page.text_content("#error-message")
        assert f"rig.json: layers[2] ({json.dumps(d['id'])}){want}" in msg, msg
        page.close()
    assert not page_errors


def test_hair_swings_after_a_head_turn_and_settles(browser, tmp_path, page_errors):
    """A made rig's sway parameters under the viewer's hair physics: still until the head
    moves; a 30° turn swings them, they come to rest again; off, they go back to rest."""
    from bunraku.example import example_psd_path
    from bunraku.pipeline import animate, prepare

    rig = animate(prepare(example_psd_path()))
    save(rig, tmp_path / "made.bunraku")
    sway = [p for p in ("ParamHairFront", "ParamHairSide", "ParamHairBack") if p in {q.id for q in rig.parameters}]
    assert sway
    with running(tmp_path / "made.bunraku") as server:
        page, state = viewer(browser, server.url, page_errors)
        assert state == "ready"
        page.evaluate("window.bunraku.setPhysics(true)")
        page.wait_for_timeout(300)
        assert all(abs(values(page)[p]) < 1e-9 for p in sway)  # the head has not moved
        page.evaluate("window.bunraku.setValues({ParamAngleX: 30})")
        page.wait_for_timeout(250)
        swung = values(page)
        assert max(abs(swung[p]) for p in sway) > 0.2, swung
        page.wait_for_timeout(4500)
        rest = values(page)
        assert all(abs(rest[p]) < 0.05 for p in sway), rest
        assert page.evaluate("document.getElementById('physics').checked")
        page.evaluate("window.bunraku.setPhysics(false)")
        assert all(values(page)[p] == 0 for p in sway)
        page.close()
    assert not page_errors
