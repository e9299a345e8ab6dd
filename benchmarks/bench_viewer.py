"""The web viewer in headless Chromium (software WebGL2 on SwiftShader; no GPU here): page
load time and frame time for the built-in example and a 60-layer rig.

* load: navigation start -> first frame drawn (HTML, modules, rig.json + rig.bin, every
  texture decoded and uploaded with mipmaps), median of LOADS page loads. Baseline in the
  same run: the same files fetched raw by the same page (network and server cost alone).
* draw: one frame of the on-screen canvas (2x supersampled backing store), waited for
  with a 1-pixel read, median of FRAMES. Baseline in the same run: the offline renderer
  (moderngl on llvmpipe, also 2x) drawing the same pose at the same output size.
* idle: median time between frames while the idle loop animates (requestAnimationFrame,
  compositor included) over IDLE_S seconds.

The 60-layer rig is the imported corpus bundle nearest 60 layers under
/tmp/bunraku-corpus/bundles/ when there is one, else a synthetic one
(benchmarks/synthetic.py, 60 disc layers x 242 triangles). No target on software GL; the
>= 60 fps target is for a machine with a GPU.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from bunraku.example import example_bundle_path
from bunraku.render import Renderer
from bunraku.rig import BundleError, load, save
from bunraku.testing import disc_rig as synthetic_rig
from bunraku.viewer.browser import CHROMIUM, launch, open_viewer
from bunraku.viewer.server import running

CORPUS = Path("/tmp/bunraku-corpus/bundles")
VIEWPORT = {"width": 1280, "height": 800}
LOADS = 5
FRAMES = 30
IDLE_S = 3.0

RAW_FETCH = """async () => {
  const t = performance.now();
  const doc = await (await fetch("bundle/rig.json", {cache: "no-store"})).json();
  await (await fetch("bundle/" + doc.buffer.uri, {cache: "no-store"})).arrayBuffer();
  await Promise.all(doc.layers.map(async (l) => (await fetch("bundle/" + l.texture, {cache: "no-store"})).arrayBuffer()));
  return performance.now() - t;
}"""


def sixty_layer_bundle(tmp: Path) -> tuple[Path, str]:
    """The corpus bundle nearest 60 layers that loads (the importer may be writing more), or
    a synthetic 60-layer one."""
    found = []
    if CORPUS.is_dir():
        for b in sorted(CORPUS.iterdir()):
            try:
                found.append((abs(len(json.loads((b / "rig.json").read_text())["layers"]) - 60), b.name, b))
            except (OSError, ValueError, KeyError, TypeError):
                continue
    for _, name, b in sorted(found):
        try:
            load(b)
        except BundleError:
            continue
        return b, f"corpus {name}"
    path = tmp / "synthetic60.bunraku"
    save(synthetic_rig(60, grid=12, size=1024), path)
    return path, "synthetic"


def measure(ctx, bundle: Path) -> dict:
    rig = load(bundle)
    with running(bundle) as server:
        loads, raws = [], []
        for _ in range(LOADS):
            page, state = open_viewer(ctx, server.url)
            if state != "ready":
                raise SystemExit(f"{bundle}: the viewer shows an error: {page.text_content('#error-message')}")
            loads.append(page.evaluate("window.bunraku.loadMs"))
            raws.append(page.evaluate(RAW_FETCH))
            page.close()
        page, _ = open_viewer(ctx, server.url)
        b = page.evaluate(f"window.bunraku.bench({FRAMES})")
        page.check("#idle")
        page.wait_for_timeout(IDLE_S * 1000)
        idle = page.evaluate("(() => { const f = window.bunraku.viewer.frameTimes; return [...f].sort((a, b) => a - b)[f.length >> 1]; })()")
        page.close()
    out_w, out_h = b["width"] // 2, b["height"] // 2
    r = Renderer(rig, size=max(out_w, out_h))
    p0 = rig.parameters[0]
    poses = [{p0.id: p0.min + (p0.max - p0.min) * k / 9} for k in range(10)] if rig.parameters else [{}]
    r.render_premultiplied(poses[0])
    times = []
    for k in range(FRAMES // 3):
        t = time.perf_counter()
        r.render_premultiplied(poses[k % len(poses)])
        times.append(time.perf_counter() - t)
    r.release()
    return {
        "layers": len(rig.layers),
        "triangles": sum(l.mesh.triangle_count for l in rig.layers),
        "backing": f"{b['width']}x{b['height']}",
        "load_ms": statistics.median(loads),
        "raw_fetch_ms": statistics.median(raws),
        "draw_ms": b["median_ms"],
        "idle_frame_ms": idle,
        "offline_ms": statistics.median(times) * 1e3,
    }


def main() -> None:
    if not CHROMIUM.exists():
        raise SystemExit(f"{CHROMIUM} is absent: `make bootstrap-test` installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        big, origin = sixty_layer_bundle(Path(tmp))
        rows = []
        with sync_playwright() as p:
            ctx = launch(p, Path(tmp) / "profile", viewport=VIEWPORT)
            for name, bundle in (("example", example_bundle_path()), (f"60-layer ({origin})", big)):
                rows.append((name, measure(ctx, bundle)))
            ctx.close()
    print(f"bunraku view in headless Chromium (SwiftShader), viewport {VIEWPORT['width']}x{VIEWPORT['height']}:")
    print(f"{'rig':<36} {'layers':>6} {'tris':>6} {'backing':>10} {'load ms':>8} {'raw fetch':>9} "
          f"{'draw ms':>8} {'fps':>5} {'idle ms':>8} {'offline ms':>10} {'draw/offline':>12}")
    for name, m in rows:
        print(f"{name:<36} {m['layers']:>6} {m['triangles']:>6} {m['backing']:>10} {m['load_ms']:>8.0f} "
              f"{m['raw_fetch_ms']:>9.0f} {m['draw_ms']:>8.1f} {1e3 / m['draw_ms']:>5.1f} {m['idle_frame_ms']:>8.1f} "
              f"{m['offline_ms']:>10.1f} {m['draw_ms'] / m['offline_ms']:>12.2f}")
    print("load = navigation start -> first frame; raw fetch = the same files fetched without decoding "
          "(baseline); draw = one synced frame; offline = bunraku.render at the same output size (baseline)")


if __name__ == "__main__":
    main()
