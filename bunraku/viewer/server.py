"""The web server behind ``bunraku view``: the viewer's static files and one bundle, nothing else.

URL layout (all GET/HEAD):

* ``/`` and ``/<name>`` for the files in ``bunraku/viewer/static/`` (the page and its modules);
* ``/glsl/layer.vert`` and ``/glsl/layer.frag``: the offline renderer's shaders, so the page
  draws with the same GLSL;
* ``/bundle/rig.json`` plus exactly the files that rig.json names (its buffer and the layer
  textures), each resolved and checked on every request to stay inside the bundle
  directory, then opened one path component at a time without following links (a file
  swapped for a link after its first fetch is not served), and only if it is a regular file.

Anything else is 404; a request path that tries to climb out (``..`` or ``.`` segments,
backslashes, NUL, percent-encoded or double-encoded variants of those) is refused with 400
before any file is looked at. Bound to a loopback address the server also refuses requests
whose Host header names another host (a DNS-rebinding page cannot read the bundle); a
request without exactly one Host header is 400.

Connections are bounded: at most ``max_connections`` at once (more are answered 503 and
closed), and a request must arrive whole within ``request_timeout`` seconds of the
connection (or the previous response) being ready for it, so half-open and slow-drip
connections are dropped. A client that goes away mid-response is not logged.
"""

from __future__ import annotations

import io
import ipaddress
import json
import os
import socket
import stat
import sys
import threading
import time
import webbrowser
from collections.abc import Iterator
from contextlib import contextmanager
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path, PurePosixPath
from typing import TextIO
from urllib.parse import unquote, urlsplit

import bunraku
from bunraku.rig.bundle import RIG_JSON

STATIC_DIR = Path(__file__).resolve().parent / "static"
GLSL_DIR = Path(bunraku.__file__).resolve().parent / "render" / "glsl"
GLSL_FILES = ("layer.vert", "layer.frag")
BUNDLE_PREFIX = "/bundle/"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
# Seconds a connection may take to send one whole request (line and headers), and to
# accept each chunk of a response: a browser sends a request in milliseconds.
REQUEST_TIMEOUT = 5.0
# Connections served at once (a thread each); a browser opens at most 6 to one origin.
MAX_CONNECTIONS = 32
# rig.json larger than this is served but not read for the names of the files it lists
# (a real one is a few MB at most; this bounds the viewer's memory on a hostile bundle).
MAX_RIG_JSON_BYTES = 64 * 1024 * 1024
# Response bodies go out in chunks of this size: memory stays flat whatever the file size,
# and each chunk gets its own send timeout.
CHUNK = 256 * 1024
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_O_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_O_DIRECTORY = getattr(os, "O_DIRECTORY", 0)
# A refusal sent to the connection over the cap, without a handler thread.
_BUSY = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain; charset=utf-8\r\n"
         b"Content-Length: 46\r\nConnection: close\r\n\r\n503 Service Unavailable: too many connections\n")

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
    try:
        full = (root / p).resolve()
    except (OSError, RuntimeError):  # a link loop, a name too long
        return None
    return full if full.is_relative_to(root.resolve()) else None


def open_inside(root: Path, rel: str) -> int | None:
    """A read-only descriptor of the regular file ``rel`` names under ``root`` (a resolved
    directory), or None.

    ``rel`` is resolved now and must stay inside ``root``; the resolved path is then opened
    one component at a time relative to ``root`` with ``O_NOFOLLOW``, so a component
    swapped for a link between the check and the open makes the open fail instead of
    leaving the bundle. FIFOs, devices and folders are refused (opened non-blocking, so a
    FIFO cannot stall the thread)."""
    full = _inside(root, rel)
    if full is None or full == root:
        return None
    parts = full.relative_to(root).parts
    try:
        if os.open in os.supports_dir_fd:
            d = os.open(root, os.O_RDONLY | _O_DIRECTORY | _O_CLOEXEC)
            try:
                for name in parts[:-1]:
                    nd = os.open(name, os.O_RDONLY | _O_DIRECTORY | _O_NOFOLLOW | _O_CLOEXEC, dir_fd=d)
                    os.close(d)
                    d = nd
                fd = os.open(parts[-1], os.O_RDONLY | _O_NOFOLLOW | os.O_NONBLOCK | _O_CLOEXEC, dir_fd=d)
            finally:
                os.close(d)
        else:  # no openat (Windows): the resolve-time check is what holds
            fd = os.open(full, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    except OSError:
        return None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        return None
    return fd


def _names_in(doc) -> list[str]:
    """The bundle files a parsed rig.json names: its buffer and the layers' textures."""
    names = []
    if isinstance(doc, dict):
        buf = doc.get("buffer")
        if isinstance(buf, dict) and isinstance(buf.get("uri"), str):
            names.append(buf["uri"])
        layers = doc.get("layers")
        for layer in layers if isinstance(layers, list) else []:
            if isinstance(layer, dict) and isinstance(layer.get("texture"), str):
                names.append(layer["texture"])
    return names


class _DeadlineReader(io.RawIOBase):
    """The request side of a connection: each read waits at most until ``deadline``
    (``time.monotonic()`` seconds), so a request trickled in byte by byte still ends
    within the timeout. Raises TimeoutError past it."""

    def __init__(self, sock: socket.socket):
        super().__init__()
        self.sock = sock
        self.deadline = time.monotonic() + REQUEST_TIMEOUT

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        left = self.deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("request not complete in time")
        self.sock.settimeout(left)
        return self.sock.recv_into(b)


class ViewerServer(ThreadingHTTPServer):
    """Serves the viewer for the bundle directory ``bundle`` (which may be broken or
    missing: the page then shows the error).

    ``request_timeout`` and ``max_connections`` (class attributes, see the module doc)
    bound what idle or slow clients can hold."""

    daemon_threads = True
    request_timeout = REQUEST_TIMEOUT
    max_connections = MAX_CONNECTIONS

    def __init__(self, bundle: Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        self.bundle = Path(bundle).resolve()
        self.host = host
        self.static = {p.name: p for p in STATIC_DIR.iterdir() if p.is_file() and p.suffix in _TYPES}
        self._names_lock = threading.Lock()
        self._names_key: tuple | None = None
        self._names: frozenset[str] = frozenset()
        self._slots = threading.BoundedSemaphore(self.max_connections)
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

    def process_request(self, request, client_address) -> None:
        # Over the cap: a fixed 503 and close, with no thread and no wait on the client.
        if not self._slots.acquire(blocking=False):
            try:
                request.settimeout(0)
                request.send(_BUSY)
            except OSError:
                pass
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def handle_error(self, request, client_address) -> None:
        """A client that hangs up or stalls is routine: nothing logged. Anything else is
        one line, never a traceback."""
        e = sys.exc_info()[1]
        if isinstance(e, (ConnectionError, TimeoutError)):
            return
        sys.stderr.write(f"bunraku view: error answering {client_address[0]}: {type(e).__name__}: {e}\n")

    def bundle_names(self) -> frozenset[str]:
        """The bundle-relative paths the page may fetch: rig.json and what it names.

        Re-read when rig.json changes (inode, size or mtime), so a bundle rewritten while
        the viewer runs (an edit, a re-export) is served as it now is. Only names are
        kept: where each leads is resolved and checked on every request."""
        try:
            st = os.stat(self.bundle / RIG_JSON)
            key = (st.st_ino, st.st_mtime_ns, st.st_size)
        except OSError:
            key = None
        with self._names_lock:
            if key != self._names_key:
                self._names = frozenset([RIG_JSON, *_names_in(self._read_rig_json())]) if key else frozenset()
                self._names_key = key
            return self._names

    def _read_rig_json(self):
        """rig.json parsed (None when missing, outside the bundle, too large or invalid)."""
        fd = open_inside(self.bundle, RIG_JSON)
        if fd is None:
            return None
        with os.fdopen(fd, "rb") as f:
            data = f.read(MAX_RIG_JSON_BYTES + 1)
        if len(data) > MAX_RIG_JSON_BYTES:
            return None
        try:
            return json.loads(data.decode("utf-8"))
        except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
            return None

    def bundle_files(self) -> dict[str, Path]:
        """{bundle-relative path: file, resolved now} for the names of ``bundle_names``
        that resolve inside the bundle at this moment."""
        out = {}
        for n in self.bundle_names():
            full = _inside(self.bundle, n)
            if full is not None:
                out[n] = full
        return out

    def open_bundle_file(self, rel: str) -> int | None:
        """A descriptor of bundle file ``rel`` if rig.json names it and it is, now, a
        regular file inside the bundle (:func:`open_inside`); else None."""
        return open_inside(self.bundle, rel) if rel in self.bundle_names() else None


class _Handler(BaseHTTPRequestHandler):
    server: ViewerServer
    server_version = "bunraku-view"
    sys_version = ""
    # Keep-alive: the page fetches rig.json, rig.bin and every texture over one connection.
    protocol_version = "HTTP/1.1"

    def setup(self) -> None:
        super().setup()
        # Replace the buffered reader: the same buffering over a deadline-bound socket read
        # (the old one is closed, else the socket's real close waits for its collection).
        self.rfile.close()
        self._reader = _DeadlineReader(self.connection)
        self.rfile = io.BufferedReader(self._reader)

    def handle_one_request(self) -> None:
        # The clock for one request starts when the server is ready to read it.
        self._reader.deadline = time.monotonic() + self.server.request_timeout
        super().handle_one_request()

    def do_GET(self) -> None:
        self._serve(body=True)

    def do_HEAD(self) -> None:
        self._serve(body=False)

    def log_message(self, format: str, *args) -> None:
        # Quiet on success: the terminal shows the URL and errors, not every texture fetch.
        pass

    def log_error(self, format: str, *args) -> None:
        # http.server reports a timed-out (idle keep-alive or half-open) connection here:
        # routine, not logged.
        if args and isinstance(args[0], TimeoutError):
            return
        sys.stderr.write(f"bunraku view: {format % args}\n")

    def _serve(self, body: bool) -> None:
        hosts = self.headers.get_all("Host") or []
        if len(hosts) != 1:
            # HTTP/1.1 requires exactly one (RFC 9112 3.2); without it the check below is void.
            return self._fail(HTTPStatus.BAD_REQUEST, f"{len(hosts) or 'no'} Host headers (exactly one is needed)", body)
        allowed_hosts = self.server.allowed_hosts()
        host = hosts[0]
        if allowed_hosts is not None and host.lower() not in allowed_hosts:
            return self._fail(HTTPStatus.FORBIDDEN, f"unexpected Host header {host!r}", body)
        # The target as sent: http.server rewrites a leading "//" in self.path.
        words = self.requestline.split()
        path = clean_request_path(words[1] if len(words) >= 2 else "")
        if path is None:
            return self._fail(HTTPStatus.BAD_REQUEST, "path not allowed", body)
        name, fd = self._open(path)
        if fd is None:
            return self._fail(HTTPStatus.NOT_FOUND, f"{path}: not found", body)
        with os.fdopen(fd, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            self._head(HTTPStatus.OK, size, _TYPES.get(PurePosixPath(name).suffix, "application/octet-stream"))
            if body:
                self._copy(f, size)

    def _open(self, path: str) -> tuple[str, int | None]:
        """(the file name ``path`` (a clean request path) stands for, a descriptor of it or None)."""
        if path.startswith(BUNDLE_PREFIX):
            name = path[len(BUNDLE_PREFIX):]
            return name, self.server.open_bundle_file(name)
        if path.startswith("/glsl/"):
            name = path[len("/glsl/"):]
            return name, open_inside(GLSL_DIR, name) if name in GLSL_FILES else None
        name = path[1:] or "index.html"
        return name, open_inside(STATIC_DIR, name) if name in self.server.static else None

    def _copy(self, f, size: int) -> None:
        """Send ``size`` bytes of ``f`` in chunks, each with its own send timeout; a file
        that shrank meanwhile ends the connection (the client sees a short body)."""
        left = size
        while left > 0:
            chunk = f.read(min(CHUNK, left))
            if not chunk:
                self.close_connection = True
                return
            self.wfile.write(chunk)
            left -= len(chunk)

    def _fail(self, status: HTTPStatus, message: str, body: bool) -> None:
        self._send(status, f"{status.value} {status.phrase}: {message}\n".encode(), "text/plain; charset=utf-8", body)

    def _send(self, status: HTTPStatus, data: bytes, ctype: str, body: bool) -> None:
        self._head(status, len(data), ctype)
        if body:
            self.wfile.write(data)

    def _head(self, status: HTTPStatus, length: int, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(length))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        if ctype.startswith("text/html"):
            self.send_header("Content-Security-Policy", _CSP)
        # Sends wait at most this long for each write (the reader set a shorter deadline).
        self.connection.settimeout(self.server.request_timeout)
        self.end_headers()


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
def running(bundle: Path, host: str = DEFAULT_HOST, port: int = 0,
            server_class: type[ViewerServer] = ViewerServer) -> Iterator[ViewerServer]:
    """A ViewerServer (or ``server_class``, a subclass) answering on a background thread
    for the ``with`` block (tests, benchmarks, scripts); port 0 picks a free port (see
    ``.url``)."""
    server = server_class(bundle, host, port)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        t.join()
