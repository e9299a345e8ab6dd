"""``bunraku view BUNDLE``."""

from __future__ import annotations

import errno
import sys
from pathlib import Path

from bunraku.errors import UserError
from bunraku.rig.bundle import BundleError, load
from bunraku.viewer.server import DEFAULT_HOST, DEFAULT_PORT, serve


def _view(args) -> int:
    bundle = Path(args.bundle)
    if not bundle.exists():
        raise UserError(f"{bundle}: no such bundle")
    if not bundle.is_dir():
        raise UserError(f"{bundle}: not a bundle directory (expected a folder holding rig.json)")
    try:
        load(bundle)
    except BundleError as e:
        # Serve it anyway: the page shows the same problem where the user is looking.
        print(f"bunraku view: warning: {e}", file=sys.stderr)
    try:
        return serve(bundle, args.host, args.port, open_browser=not args.no_browser)
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            raise UserError(f"--port {args.port}: already in use (pick another, or --port 0 for any free one)") from None
        if e.errno == errno.EACCES:
            raise UserError(f"--port {args.port}: permission denied (ports below 1024 need privileges)") from None
        raise UserError(f"--host {args.host} --port {args.port}: cannot listen there ({e.strerror or e})") from None


def register(sub) -> None:
    p = sub.add_parser(
        "view",
        help="open a bundle in the WebGL2 viewer (parameter sliders, overlays, snapshots)",
        description="Serve the viewer page and BUNDLE on this machine and open it in a browser. "
        "Only the viewer's own files and that one bundle are served.",
    )
    p.add_argument("bundle", metavar="BUNDLE", help="a .bunraku bundle directory")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; 0 picks a free one)")
    p.add_argument(
        "--host", default=DEFAULT_HOST,
        help=f"address to listen on (default {DEFAULT_HOST}; anything but loopback exposes the bundle and warns)",
    )
    p.add_argument("--no-browser", action="store_true", help="print the URL but do not open a browser")
    p.set_defaults(func=_view)
