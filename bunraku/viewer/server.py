"""The web server behind ``bunraku view``: the viewer's static files and one bundle, nothing else.

URL layout (all GET/HEAD):

* ``/`` and ``/<name>`` for the files in ``bunraku/viewer/static/`` (the page and its modules);
* ``/glsl/layer.vert`` and ``/glsl/layer.frag``: the offline renderer's shaders, so the page
  draws with the same GLSL;
* ``/bundle/rig.json`` plus exactly the files that rig.json names (its buffer and the layer
  textures), each checked to stay inside the bundle directory after resolving links.

Anything else is 404; a request path that tries to climb out (``..`` or ``.`` segments,
backslashes, NUL, percent-encoded or double-encoded variants of those) is refused with 400
before any file is looked at. Bound to a loopback address the server also refuses requests
whose Host header names another host (a DNS-rebinding page cannot read the bundle).
"""

from __future__ import annotations

import ipaddress
import json
import socket
import sys
import threading
import webbrowser
from contextlib import contextmanager
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path, PurePosixPath
from typing import Iterator, TextIO
from urllib.parse import unquote, urlsplit

import bunraku
from bunraku.rig.bundle import RIG_JSON

STATIC_DIR = Path(__file__).resolve().parent / "static"
GLSL_DIR = Path(bunraku.__file__).resolve().parent / "render" / "glsl"
GLSL_FILES = ("layer.vert", "layer.frag")
BUNDLE_PREFIX = "/bundle/"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".json": "application/json",
    ".bin": "application/octet-stream",
    ".png": "image/png",
    ".vert": "text/plain; charset=utf-8",
    ".frag": "text/plain; charset=utf-8",
}
# The page needs nothing from elsewhere; say so, so an injected script could not phone home.
_CSP = (
    "default-src 'self'; img-src 'self' blob: data:; style-src 'self'; script-src 'self'; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP literals (127.0.0.0/8, ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def clean_request_path(target: str) -> str | None:
    """The decoded absolute path of a request target, or None when it must be refused.

    ``target`` is the raw request-line target (origin form ``/a/b?q`` or absolute form
    ``http://h/a/b``). Decoding happens once; a ``%`` left afterwards means double
    encoding and is refused rather than decoded again."""
    if target.lower().startswith(("http://", "https://")):
        target = urlsplit(target).path
    # not urlsplit for the origin form: it would read "//host/x" as a network location
    path = target.split("?", 1)[0].split("#", 1)[0]
    try:
        decoded = unquote(path, errors="strict")
    except (ValueError, UnicodeDecodeError):
        return None
    if not decoded.startswith("/") or any(c in decoded for c in "%\\\0"):
        return None
    segments = decoded.split("/")[1:]
    if any(s in (".", "..") for s in segments) or any(s == "" for s in segments[:-1]):
        return None
    return decoded


def _inside(root: Path, rel: str) -> Path | None:
    """``root/rel`` resolved, if ``rel`` is a plain relative path that stays inside ``root``."""
    p = PurePosixPath(rel)
    if not rel or p.is_absolute() or ".." in p.parts or "\\" in rel or "\0" in rel:
        return None
    full = (root / p).resolve()
    return full if full.is_relative_to(root.resolve()) else None


class ViewerServer(ThreadingHTTPServer):
    """Serves the viewer for the bundle directory ``bundle`` (which may be broken or
    missing: the page then shows the error)."""

    daemon_threads = True

    def __init__(self, bundle: Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        self.bundle = Path(bundle).resolve()
        self.host = host
        self.static = {p.name: p for p in STATIC_DIR.iterdir() if p.is_file() and p.suffix in _TYPES}
        self._allow_lock = threading.Lock()
        self._allow_key: tuple | None = None
        self._allowed: dict[str, Path] = {}
        if ":" in host.strip("[]"):
            self.address_family = socket.AF_INET6
        super().__init__((host.strip("[]"), port), _Handler)

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    @property
    def url(self) -> str:
        h = self.host.strip("[]")
        return f"http://[{h}]:{self.port}/" if ":" in h else f"http://{h}:{self.port}/"

    def allowed_hosts(self) -> set[str] | None:
        """Acceptable Host headers, or None when any is (bound to a non-loopback address)."""
        if not is_loopback(self.host):
            return None
        p = self.port
        return {f"127.0.0.1:{p}", f"localhost:{p}", f"[::1]:{p}", f"{self.host}:{p}"}

    def bundle_files(self) -> dict[str, Path]:
        """{bundle-relative path: file} the page may fetch: rig.json and what it names.

        Re-read when rig.json changes, so a bundle rewritten while the viewer runs (an
        edit, a re-export) is served as it now is."""
        src = self.bundle / RIG_JSON
        try:
            st = src.stat()
            key = (st.st_mtime_ns, st.st_size)
        except OSError:
            key = None
        with self._allow_lock:
            if key != self._allow_key:
                self._allowed = self._read_allowed(src) if key else {}
                self._allow_key = key
            return self._allowed

    def _read_allowed(self, src: Path) -> dict[str, Path]:
        names = [RIG_JSON]
        try:
            doc = json.loads(src.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            doc = None
        if isinstance(doc, dict):
            buf = doc.get("buffer")
            if isinstance(buf, dict) and isinstance(buf.get("uri"), str):
                names.append(buf["uri"])
            for layer in doc.get("layers") or []:
                if isinstance(layer, dict) and isinstance(layer.get("texture"), str):
                    names.append(layer["texture"])
        out = {}
        for n in names:
            full = _inside(self.bundle, n)
            if full is not None:
                out[n] = full
        return out


class _Handler(BaseHTTPRequestHandler):
    server: ViewerServer
    server_version = "bunraku-view"
    sys_version = ""
    # Keep-alive: the page fetches rig.json, rig.bin and every texture over one connection.
    protocol_version = "HTTP/1.1"

    def do_GET(self) -> None:
        self._serve(body=True)

    def do_HEAD(self) -> None:
        self._serve(body=False)

    def log_message(self, format: str, *args) -> None:
        # Quiet on success: the terminal shows the URL and errors, not every texture fetch.
        pass

    def log_error(self, format: str, *args) -> None:
        sys.stderr.write(f"bunraku view: {format % args}\n")

    def _serve(self, body: bool) -> None:
        allowed_hosts = self.server.allowed_hosts()
        host = self.headers.get("Host")
        if allowed_hosts is not None and host is not None and host.lower() not in allowed_hosts:
            return self._fail(HTTPStatus.FORBIDDEN, f"unexpected Host header {host!r}", body)
        # The target as sent: http.server rewrites a leading "//" in self.path.
        words = self.requestline.split()
        path = clean_request_path(words[1] if len(words) >= 2 else "")
        if path is None:
            return self._fail(HTTPStatus.BAD_REQUEST, "path not allowed", body)
        file = self._resolve(path)
        if file is None:
            return self._fail(HTTPStatus.NOT_FOUND, f"{path}: not found", body)
        try:
            data = file.read_bytes()
        except OSError:
            return self._fail(HTTPStatus.NOT_FOUND, f"{path}: not found", body)
        self._send(HTTPStatus.OK, data, _TYPES.get(file.suffix, "application/octet-stream"), body)

    def _resolve(self, path: str) -> Path | None:
        if path.startswith(BUNDLE_PREFIX):
            return self.server.bundle_files().get(path[len(BUNDLE_PREFIX):])
        if path.startswith("/glsl/"):
            name = path[len("/glsl/"):]
            return GLSL_DIR / name if name in GLSL_FILES else None
        name = path[1:] or "index.html"
        return self.server.static.get(name)

    def _fail(self, status: HTTPStatus, message: str, body: bool) -> None:
        self._send(status, f"{status.value} {status.phrase}: {message}\n".encode(), "text/plain; charset=utf-8", body)

    def _send(self, status: HTTPStatus, data: bytes, ctype: str, body: bool) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        if ctype.startswith("text/html"):
            self.send_header("Content-Security-Policy", _CSP)
        self.end_headers()
        if body:
            self.wfile.write(data)


def serve(
    bundle: Path,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    open_browser: bool = True,
    out: TextIO = sys.stdout,
    err: TextIO = sys.stderr,
) -> int:
    """Run the viewer until Ctrl-C; returns the exit code (0 on a clean stop).

    Raises OSError when the address cannot be bound (the caller turns it into a
    UserError naming --host/--port)."""
    if not is_loopback(host):
        print(
            f"bunraku view: warning: --host {host} is not a loopback address; anyone who can "
            "reach this machine can open the viewer and download the bundle",
            file=err,
        )
    server = ViewerServer(bundle, host, port)
    try:
        print(f"Viewing {bundle} at {server.url}  (Ctrl-C to stop)", file=out, flush=True)
        if open_browser:
            # webbrowser can block while it starts a browser; the server must already answer.
            threading.Thread(target=webbrowser.open, args=(server.url,), daemon=True).start()
        server.serve_forever()
    except KeyboardInterrupt:
        print("bunraku view: stopped", file=out, flush=True)
    finally:
        server.server_close()
    return 0


@contextmanager
def running(bundle: Path, host: str = DEFAULT_HOST, port: int = 0) -> Iterator[ViewerServer]:
    """A ViewerServer answering on a background thread for the ``with`` block (tests,
    benchmarks, scripts); port 0 picks a free port (see ``.url``)."""
    server = ViewerServer(bundle, host, port)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        t.join()
