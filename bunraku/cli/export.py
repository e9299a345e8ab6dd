"""``bunraku export BUNDLE --to cubism|inochi2d|psd -o OUT_DIR``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from bunraku.cli.args import load_bundle
from bunraku.errors import UserError
from bunraku.export import FORMATS

#: Most random poses --verify compares (each one is a Core update and a pose, about a
#: millisecond: 10,000 take seconds, not minutes).
MAX_VERIFY = 10_000
#: Longest model name: it names files (NAME.physics3.json, the writers' temporary
#: siblings) that must stay within the usual 255-byte file-name limit.
MAX_NAME = 200


def check_args(verify: int, max_atlases: int | None) -> None:
    """Refuse (UserError) option values that make no sense, before anything is read."""
    if not 0 <= verify <= MAX_VERIFY:
        raise UserError(f"--verify {verify}: the number of random poses must be 0 to {MAX_VERIFY:,} "
                        "(0, the default, skips the check)")
    if max_atlases is not None and max_atlases < 1:
        raise UserError(f"--max-atlases {max_atlases}: at least 1 atlas is needed")


def _name(bundle: str, given: str | None) -> str:
    """The model name: --name, else the bundle's (shortened to MAX_NAME)."""
    from bunraku.export.cubism import model_name

    if given:
        name = model_name(given)
        if len(name) > MAX_NAME:
            raise UserError(f"--name: {len(name)} characters; at most {MAX_NAME} (it names the output files)")
        return name
    stem = Path(bundle.rstrip("/")).name
    return model_name(stem[: -len(".bunraku")] if stem.endswith(".bunraku") else stem)[:MAX_NAME]


def run_export(rig, bundle: str, fmt: str, out: Path, name: str | None = None, force: bool = False,
               max_atlases: int | None = None, verify: int = 0, atlas_size: int | None = None) -> None:
    """Export and report: the one path for ``bunraku export`` and ``bunraku rig --export``."""
    from bunraku.export import export

    name = _name(bundle, name)
    t0 = time.perf_counter()
    options = {"max_atlases": max_atlases, "atlas_size": atlas_size} if fmt == "cubism" else {}
    try:
        res = export(rig, fmt, out, name=name, overwrite=force, **options)
    except OSError as e:  # a parent that is a file, a name too long, no permission, a full disk
        raise UserError(f"{out}: cannot write the export ({e.strerror or e})") from None
    for w in res.warnings:
        print(f"bunraku: warning: {w}", file=sys.stderr)
    if fmt != "cubism":
        path = out / res.main
        print(f"wrote {path} ({res.files[res.main] / 1e6:.2f} MB) in {time.perf_counter() - t0:.2f} s")
        return
    from bunraku.cubism.core import CubismModel

    moc3 = res.details["moc3"]
    model = CubismModel.from_file(out / moc3)
    print(f"wrote {out}/ ({sum(res.files.values()) / 1e6:.2f} MB, {len(res.files)} files) "
          f"in {time.perf_counter() - t0:.2f} s; official Cubism Core: moc3 version "
          f"{model.moc_version}, {model.drawable_count} drawables, {len(model.parameter_ids)} parameters")
    print(f"  load {out / res.main} in VTube Studio or any Cubism SDK")
    if verify:
        from bunraku.export.verify import verify as verify_export

        rep = verify_export(rig, (out / moc3).read_bytes(), n_random=verify)
        for label, c in (("rest", rep.rest), ("keys", rep.keys), (f"random x{verify}", rep.random)):
            print(f"  Core vs bunraku pose, {label}: max vertex error {c.max_px:.4f} px, "
                  f"max opacity error {c.max_opacity:.4f}, order mismatches {c.order_mismatches}/{c.poses}")


def _export(args) -> int:
    check_args(args.verify, args.max_atlases)
    rig = load_bundle(args.bundle)
    run_export(rig, args.bundle, args.to, Path(args.output), args.name, args.force, args.max_atlases, args.verify,
               args.atlas)
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export a rig bundle to Cubism (.moc3 + model3.json), Inochi2D (.inp) or PSD",
        description=(
            "Export a .bunraku rig. cubism: OUT_DIR becomes a Cubism 3 model folder (.moc3 "
            "format 1, model3/cdi3/physics3/idle motion3 JSON, power-of-two atlases) that the "
            "official Cubism Core reproduces exactly; inochi2d: OUT_DIR/NAME.inp; psd: "
            "OUT_DIR/NAME.psd (layered, RGBA)."
        ),
    )
    p.add_argument("bundle", metavar="BUNDLE", help="a .bunraku rig bundle")
    p.add_argument("--to", choices=FORMATS, required=True, help="target format")
    p.add_argument("-o", "--output", metavar="OUT_DIR", required=True, help="output folder")
    p.add_argument("--name", help="model / file name (default: the bundle's name)")
    p.add_argument("--force", action="store_true", help="replace existing output")
    p.add_argument("--max-atlases", type=int, default=8, metavar="N",
                   help="cubism: most texture atlas pages allowed (default 8)")
    p.add_argument("--atlas", type=int, choices=(2048, 4096, 8192), default=4096, metavar="SIZE",
                   help="cubism: atlas page side, 2048, 4096 (default) or 8192 (VTube Studio takes up to 8192); "
                   "a layer larger than a page is scaled down to fit, with a warning naming it")
    p.add_argument("--verify", type=int, nargs="?", const=200, default=0, metavar="N",
                   help="cubism: compare the official Core with bunraku's pose at rest, every "
                        "key and N random poses (default 200) and print the errors")
    p.set_defaults(func=_export)
