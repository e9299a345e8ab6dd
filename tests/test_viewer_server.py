"""``bunraku view``'s server and command, without a browser: what it serves, what it
refuses (path traversal in every spelling we know), the Host check, the CLI's errors,
the non-loopback warning and a clean stop on Ctrl-C (SIGINT to a real process)."""

from __future__ import annotations

import http.client
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bunraku.cli import main as cli_main
from bunraku.example import example_bundle_path
from bunraku.viewer import server as srv
from bunraku.viewer.server import ViewerServer, clean_request_path, is_loopback

SECRET = b"this file sits beside the bundle and must never be served\n"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    """A copy of the example bundle with a secret file beside it and a stray file inside."""
    root = tmp_path_factory.mktemp("viewer-server")
    b = root / "example.bunraku"
    shutil.copytree(example_bundle_path(), b)
    (root / "secret.txt").write_bytes(SECRET)
    (b / "notes.txt").write_bytes(SECRET)  # inside the folder, but rig.json does not name it
    (b / "textures" / "link.png").symlink_to(root / "secret.txt")
    return b


@pytest.fixture(scope="module")
def server(bundle):
    s = ViewerServer(bundle, "127.0.0.1", 0)
    t = threading.Thread(target=s.serve_forever, daemon=True)
    t.start()
    yield s
    s.shutdown()
    s.server_close()


def raw_get(server: ViewerServer, target: str, host: str | None = None, method: str = "GET") -> tuple[int, bytes]:
    """Send ``target`` byte for byte (http.client and browsers would normalise it)."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        hosthdr = host if host is not None else f"127.0.0.1:{server.port}"
        s.sendall(f"{method} {target} HTTP/1.1\r\nHost: {hosthdr}\r\nConnection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


def test_serves_the_page_shaders_and_exactly_the_bundle_files(server, bundle):
    status, body = raw_get(server, "/")
    assert status == 200 and b'<script type="module" src="viewer.js">' in body
    for name in ("viewer.js", "pose.js", "bundle.js", "viewer.css"):
        assert raw_get(server, f"/{name}")[0] == 200
    status, body = raw_get(server, "/glsl/layer.vert")
    assert status == 200 and body == (srv.GLSL_DIR / "layer.vert").read_bytes()
    doc = json.loads((bundle / "rig.json").read_text())
    assert raw_get(server, "/bundle/rig.json")[1] == (bundle / "rig.json").read_bytes()
    assert raw_get(server, "/bundle/" + doc["buffer"]["uri"])[1] == (bundle / doc["buffer"]["uri"]).read_bytes()
    tex = doc["layers"][0]["texture"]
    status, body = raw_get(server, "/bundle/" + tex)
    assert status == 200 and body == (bundle / tex).read_bytes()
    status, body = raw_get(server, "/bundle/" + tex, method="HEAD")
    assert status == 200 and body == b""
    # in the bundle folder but not named by rig.json; a link out of it; unknown paths
    for target in ("/bundle/notes.txt", "/bundle/textures/link.png", "/bundle/", "/secret.txt",
                   "/glsl/gl.py", "/server.py", "/static/viewer.js"):
        status, body = raw_get(server, target)
        assert status == 404, target
        assert SECRET not in body


def test_a_texture_named_outside_the_bundle_is_not_served(tmp_path):
    b = tmp_path / "b.bunraku"
    shutil.copytree(example_bundle_path(), b)
    (tmp_path / "secret.png").write_bytes(SECRET)
    doc = json.loads((b / "rig.json").read_text())
    (b / "textures" / "link.png").symlink_to(tmp_path / "secret.png")
    doc["layers"][0]["texture"] = "../secret.png"
    doc["layers"][1]["texture"] = "textures/link.png"
    doc["layers"][2]["texture"] = "/etc/passwd"
    (b / "rig.json").write_text(json.dumps(doc))
    s = ViewerServer(b, "127.0.0.1", 0)
    try:
        files = s.bundle_files()
    finally:
        s.server_close()
    assert set(files) == {"rig.json", doc["buffer"]["uri"]} | {l["texture"] for l in doc["layers"][3:]}


@pytest.mark.parametrize(
    "target",
    [
        "/../", "/..", "/../secret.txt", "/bundle/../secret.txt", "/bundle/../../secret.txt",
        "/%2e%2e/secret.txt", "/%2E%2E/secret.txt", "/.%2e/secret.txt", "/bundle/%2e%2e/secret.txt",
        "/bundle/..%2fsecret.txt", "/bundle/..%2Fsecret.txt", "/bundle%2f..%2fsecret.txt",
        "/%252e%252e/secret.txt", "/bundle/%252e%252e%252fsecret.txt",
        "/bundle/..\\secret.txt", "/bundle/..%5csecret.txt", "/bundle/textures/..%5c..%5c..%5csecret.txt",
        "/bundle/./rig.json", "/./index.html", "//etc/passwd", "/bundle//rig.json",
        "/bundle/rig.json%00", "/%c0%ae%c0%ae/secret.txt", "http://127.0.0.1/../secret.txt",
        "..", "secret.txt",
    ],
)
def test_path_traversal_is_refused(server, target):
    status, body = raw_get(server, target)
    assert status == 400, (target, status)
    assert SECRET not in body


def test_clean_request_path():
    assert clean_request_path("/bundle/textures/0001.png?x=1#f") == "/bundle/textures/0001.png"
    assert clean_request_path("/a%20b.png") == "/a b.png"
    assert clean_request_path("/") == "/"
    assert clean_request_path("/../") is None
    assert clean_request_path("/%2e%2e/") is None


def test_foreign_host_header_is_refused_on_loopback(server):
    status, body = raw_get(server, "/bundle/rig.json", host="evil.example:80")
    assert status == 403 and b"Host" in body
    assert raw_get(server, "/", host=f"localhost:{server.port}")[0] == 200


def test_is_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("127.3.2.1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4") and not is_loopback("example.org")


def test_non_loopback_host_warns_and_ctrl_c_stops(bundle, monkeypatch):
    def interrupted(self, *a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(ViewerServer, "serve_forever", interrupted)
    out, err = io.StringIO(), io.StringIO()
    assert srv.serve(bundle, "0.0.0.0", 0, open_browser=False, out=out, err=err) == 0
    assert "warning: --host 0.0.0.0 is not a loopback address" in err.getvalue()
    assert "http://0.0.0.0:" in out.getvalue() and "stopped" in out.getvalue()
    out, err = io.StringIO(), io.StringIO()
    srv.serve(bundle, "127.0.0.1", 0, open_browser=False, out=out, err=err)
    assert err.getvalue() == ""


def test_cli_errors(tmp_path, capsys, bundle):
    assert cli_main(["view", str(tmp_path / "nope.bunraku"), "--no-browser"]) == 2
    assert "nope.bunraku: no such bundle" in capsys.readouterr().err
    (tmp_path / "file.txt").write_text("x")
    assert cli_main(["view", str(tmp_path / "file.txt"), "--no-browser"]) == 2
    assert "not a bundle directory" in capsys.readouterr().err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert cli_main(["view", str(bundle), "--port", str(port), "--no-browser"]) == 2
    assert f"--port {port}: already in use" in capsys.readouterr().err


def test_cli_serves_prints_the_url_and_stops_cleanly_on_sigint(bundle):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(
        [sys.executable, "-m", "bunraku", "view", str(bundle), "--port", "0", "--no-browser"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        # A test run started in the background (`make test &`) inherits SIGINT ignored,
        # and Python then never raises KeyboardInterrupt: give the child a terminal's default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        line = p.stdout.readline()
        assert "http://127.0.0.1:" in line, line + p.stderr.read()
        url = line.split()[3]
        host, port = url.split("/")[2].split(":")
        c = http.client.HTTPConnection(host, int(port), timeout=10)
        c.request("GET", "/bundle/rig.json")
        r = c.getresponse()
        assert r.status == 200 and json.loads(r.read())["asset"]["format"] == "bunraku"
        c.close()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "stopped" in out and "Traceback" not in err


def test_cli_warns_but_serves_a_broken_bundle(tmp_path, monkeypatch, capsys):
    b = tmp_path / "broken.bunraku"
    shutil.copytree(example_bundle_path(), b)
    (b / "rig.bin").write_bytes(b"\0" * 8)
    monkeypatch.setattr(ViewerServer, "serve_forever", lambda self, *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    assert cli_main(["view", str(b), "--port", "0", "--no-browser"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "rig.bin" in err and "truncated" in err
