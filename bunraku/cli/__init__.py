"""The ``bunraku`` command. It only parses arguments and prints: each group of subcommands
is a module of this package with a ``register(subparsers)`` function, which calls the
library (``bunraku.pipeline`` for the main job) and reports what was written.

A ``UserError`` anywhere becomes one line on stderr and exit status 2; an
``OutputExistsError`` gets the ``--force`` hint here, once."""

from __future__ import annotations

import argparse
import importlib
import sys

from bunraku import __version__, threads
from bunraku.errors import OutputExistsError, UserError

COMMAND_MODULES = [  # the order of `bunraku --help`: the main job first
    "bunraku.cli.animate",  # rig, animate
    "bunraku.cli.decompose",
    "bunraku.cli.mesh",
    "bunraku.cli.render",  # render, loop
    "bunraku.cli.viewer",
    "bunraku.cli.edit",
    "bunraku.cli.export",
    "bunraku.cli.rig",  # info, pose
    "bunraku.cli.corpus",  # import, corpus fetch / pack
    "bunraku.cli.train",  # train, eval
    "bunraku.cli.bench",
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
        if argv is None:  # this process's own command line, not a caller's: its thread policy
            threads.configure()
        return int(args.func(args) or 0)
    except UserError as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if isinstance(e, OutputExistsError):
            msg += " (pass --force to replace it)"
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
