"""``bunraku decompose``: an image (or a layered PSD / PNG folder) -> a stack folder."""

from __future__ import annotations

import sys

from bunraku.decompose.flat import DECOMPOSERS
from bunraku.fsio import check_output


def _decompose(args) -> int:
    from bunraku.decompose.flat import decompose_image, make_decomposer
    from bunraku.decompose.load import is_layered_input, load_layer_stack
    from bunraku.decompose.pngstack import write_stack

    check_output(args.output, args.force, kind="stack")
    how = ""
    if is_layered_input(args.input):
        stack = load_layer_stack(args.input)
    else:
        # no progress line first: a bad image must end in exactly one error line
        decomposer = make_decomposer(args.decomposer)
        stack = decompose_image(args.input, decomposer)
        how = f" by {decomposer.name}"
    for note in stack.notes:
        print(f"note: {note}", file=sys.stderr)
    out = write_stack(stack, args.output, force=args.force)
    static = sum(l.static for l in stack.layers)
    print(f"wrote {out}: {len(stack.layers)} layers ({static} static) on a "
          f"{stack.width}x{stack.height} canvas{how}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "decompose",
        help="split an illustration into ordered RGBA layers (Stage 1)",
        description="Split a flat illustration into ordered RGBA layers with taxonomy "
        "classes, written as NNNN.png + stack.json (read back by every command that takes "
        "layered input). A plain or smooth-gradient background, with a flat backdrop inside "
        "it (a sheet of paper behind the character), becomes one static layer. A PSD or a "
        "folder of PNGs is read as it is layered.",
    )
    p.add_argument("input", help="image file (PNG, JPEG, WebP ...), layered .psd, or PNG folder")
    p.add_argument("-o", "--output", required=True, metavar="STACK_DIR", help="output folder")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--decomposer", choices=DECOMPOSERS, default="auto",
                   help="auto (default): learned when its weights ship, else single; learned: "
                   "segmentation + completion of hidden parts; segment: segmentation only; "
                   "single: the character as one layer")
    p.set_defaults(func=_decompose)
