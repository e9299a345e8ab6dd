"""``bunraku render`` and ``bunraku loop``."""

from __future__ import annotations

from pathlib import Path

from bunraku.cli.args import add_set_option, load_bundle, parse_set
from bunraku.errors import UserError
from bunraku.fsio import check_output
from bunraku.render.video import ANIM_FORMATS, check_fps, write_animation, write_png
from bunraku.rig.pose import Poser


def parse_color(text: str | None) -> tuple[int, int, int] | None:
    """``"#rrggbb"`` / ``"r,g,b"`` / ``"none"`` -> an RGB tuple or None (transparent)."""
    if text is None or text.lower() in ("none", "transparent"):
        return None
    t = text.strip().lstrip("#")
    try:
        if "," in t:
            rgb = tuple(int(c) for c in t.split(","))
        elif len(t) == 6:
            rgb = tuple(int(t[i : i + 2], 16) for i in (0, 2, 4))
        else:
            raise ValueError
        if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
            raise ValueError
    except ValueError:
        raise UserError(f"--background {text!r}: expected #rrggbb, r,g,b or none") from None
    return rgb  # type: ignore[return-value]


def _render(args) -> int:
    from bunraku.render.gl import Renderer, check_render_size

    out = Path(args.output)
    if out.suffix.lower() != ".png":
        raise UserError(f"{out}: bunraku render writes .png (use bunraku loop for animations)")
    # every argument is checked before the bundle is read
    check_render_size(args.size)
    values = parse_set(args.set)
    background = parse_color(args.background)
    check_output(out, args.force)
    rig = load_bundle(args.bundle)
    Poser(rig).values(values)  # unknown ids fail before any work
    r = Renderer(rig, args.size)
    try:
        img = r.render(values, background)
    finally:
        r.release()
    write_png(img, out, overwrite=args.force)
    print(f"wrote {out} ({img.shape[1]}x{img.shape[0]})")
    return 0


def _loop(args) -> int:
    from tqdm import tqdm

    from bunraku.render.gl import check_render_size
    from bunraku.render.loop import check_frames, loop_values, render_frames

    out = Path(args.output)
    if out.suffix.lower() not in ANIM_FORMATS:
        raise UserError(f"{out}: unsupported animation format {out.suffix!r} (use {', '.join(sorted(ANIM_FORMATS))})")
    # every argument is checked before the bundle is read or a frame rendered
    check_frames(args.frames)
    check_fps(args.fps)
    check_render_size(args.size)
    base = parse_set(args.set)
    bg = parse_color(args.background) or (255, 255, 255)
    check_output(out, args.force)
    rig = load_bundle(args.bundle)
    vals = loop_values(rig, args.param, args.frames, base)
    frames = render_frames(rig, vals, args.size, progress=lambda it: tqdm(it, desc="render", unit="frame"))
    write_animation(frames, out, fps=args.fps, background=bg, overwrite=args.force)
    print(f"wrote {out} ({len(frames)} frames, {frames[0].shape[1]}x{frames[0].shape[0]})")
    return 0


def register(sub) -> None:
    p = sub.add_parser("render", help="render one pose to PNG", description="Render one pose of a bundle to a PNG.")
    p.add_argument("bundle", help="a .bunraku bundle directory")
    p.add_argument("-o", "--output", required=True, help="output .png")
    add_set_option(p)
    p.add_argument("--size", type=int, default=None, help="longest side in pixels (default: canvas size)")
    p.add_argument("--background", default=None, help="#rrggbb, r,g,b or none (default: transparent)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=_render)

    p = sub.add_parser("loop", help="render a parameter loop to a video/animation",
                       description="Render a loop rest -> max -> rest -> min -> rest of one parameter "
                       "to .mp4, .webm (with alpha), .gif, .apng or .webp.")
    p.add_argument("bundle", help="a .bunraku bundle directory")
    p.add_argument("--param", required=True, help="parameter id to sweep, e.g. ParamAngleX")
    p.add_argument("-o", "--output", required=True, help="output .mp4|.webm|.gif|.apng|.webp")
    p.add_argument("--frames", type=int, default=24, help="frames per cycle (default 24, the paper's loops)")
    p.add_argument("--fps", type=float, default=24.0, help="frames per second (default 24)")
    add_set_option(p)
    p.add_argument("--size", type=int, default=None, help="longest side in pixels (default: canvas size)")
    p.add_argument("--background", default=None, help="background for formats without alpha (default white)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=_loop)
