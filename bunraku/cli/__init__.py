"""The ``bunraku`` command. Each subcommand lives in the module of the package that owns
it (``bunraku/<pkg>/commands.py`` with a ``register(subparsers)`` function)."""

from __future__ import annotations

import argparse
import importlib
import sys

from bunraku import __version__
from bunraku.errors import UserError

COMMAND_MODULES = [  # the order of `bunraku --help`: the main job first
    "bunraku.animate.commands",  # rig, animate
    "bunraku.decompose.commands",
    "bunraku.mesh.commands",
    "bunraku.render.commands",
    "bunraku.viewer.commands",
    "bunraku.edit.commands",
    "bunraku.export.commands",
    "bunraku.rig.commands",  # info, pose
    "bunraku.corpus.commands",
    "bunraku.corpus.pack",
    "bunraku.train.commands",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bunraku",
        description="Turn a character illustration or layered PSD into a drivable Live2D rig.",
    )
    parser.add_argument("--version", action="version", version=f"bunraku {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        msg = str(e)
        print(f"bunraku: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bunraku: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # output piped into `head` and the like: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
