"""The viewer server under hostile clients and hostile bundles: every
request re-resolves and re-checks its file (a texture swapped for a link after its first
fetch is not served), a request without one Host header is 400, half-open and slow-drip
connections are dropped after the request timeout, concurrent connections are capped,
and a client that hangs up mid-response leaves no traceback. Loopback traffic only, each
socket with a timeout."""

from __future__ import annotations

import json
import os
import shutil
import socket
import struct
import threading
import time
from pathlib import Path

import pytest

from bunraku.example import example_bundle_path
from bunraku.viewer.server import ViewerServer, running

SECRET = b"secret beside the bundle, never to be served\n"


@pytest.fixture
def bundle(tmp_path) -> Path:
    b = tmp_path / "example.bunraku"
    shutil.copytree(example_bundle_path(), b)
    (tmp_path / "secret.png").write_bytes(SECRET)
    outside = tmp_path / "outside"
    outside.mkdir()
    for tex in json.loads((b / "rig.json").read_text())["layers"]:
        # a folder outside the bundle with the same file names as the bundle's textures
        (outside / Path(tex["texture"]).name).write_bytes(SECRET)
    return b


def serving(bundle: Path, cls=ViewerServer):
    return running(bundle, "127.0.0.1", 0, server_class=cls)


def connect(server: ViewerServer) -> socket.socket:
    return socket.create_connection(("127.0.0.1", server.port), timeout=5)


def request(server: ViewerServer, head: str) -> tuple[int, bytes]:
    """Send a raw request head (lines without the final blank line); (status, body)."""
    with connect(server) as s:
        s.sendall((head + "\r\nConnection: close\r\n\r\n").encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    top, _, body = data.partition(b"\r\n\r\n")
    return int(top.split()[1]), body


def get(server: ViewerServer, path: str) -> tuple[int, bytes]:
    return request(server, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{server.port}")


def first_texture(bundle: Path) -> str:
    return json.loads((bundle / "rig.json").read_text())["layers"][0]["texture"]


def test_a_texture_swapped_for_a_link_after_its_first_fetch_is_not_served(bundle):
    tex = first_texture(bundle)
    with serving(bundle) as s:
        status, body = get(s, "/bundle/" + tex)
        assert status == 200 and body == (bundle / tex).read_bytes()
        (bundle / tex).unlink()
        (bundle / tex).symlink_to(bundle.parent / "secret.png")
        status, body = get(s, "/bundle/" + tex)
        assert status == 404 and SECRET not in body


def test_a_texture_folder_swapped_for_a_link_is_not_served(bundle):
    tex = first_texture(bundle)
    folder = (bundle / tex).parent
    with serving(bundle) as s:
        assert get(s, "/bundle/" + tex)[0] == 200
        shutil.rmtree(folder)
        folder.symlink_to(bundle.parent / "outside", target_is_directory=True)
        status, body = get(s, "/bundle/" + tex)
        assert status == 404 and SECRET not in body
        assert get(s, "/bundle/rig.json")[0] == 200


def test_a_fifo_named_as_a_texture_does_not_stall_the_server(bundle):
    tex = first_texture(bundle)
    (bundle / tex).unlink()
    os.mkfifo(bundle / tex)
    with serving(bundle) as s:
        assert get(s, "/bundle/" + tex)[0] == 404


@pytest.mark.parametrize("hosts", [[], ["127.0.0.1:{port}", "127.0.0.1:{port}"]])
def test_a_request_without_exactly_one_host_header_is_400(bundle, hosts):
    with serving(bundle) as s:
        head = "\r\n".join(["GET /bundle/rig.json HTTP/1.1"] + [f"Host: {h.format(port=s.port)}" for h in hosts])
        status, body = request(s, head)
        assert status == 400 and b"Host" in body
        assert get(s, "/bundle/rig.json")[0] == 200


class Quick(ViewerServer):
    request_timeout = 0.5


def closed_within(s: socket.socket, seconds: float) -> bool:
    """True when the server closes ``s`` (recv returns b"") within ``seconds``."""
    s.settimeout(seconds)
    try:
        return s.recv(1024) == b""
    except TimeoutError:
        return False


def test_a_half_open_connection_is_closed_after_the_request_timeout(bundle):
    with serving(bundle, Quick) as s:
        with connect(s) as idle:
            t0 = time.monotonic()
            assert closed_within(idle, 4)
            assert time.monotonic() - t0 < 3


def test_a_slow_drip_request_is_closed_at_its_deadline(bundle):
    head = f"GET /bundle/rig.json HTTP/1.1\r\nHost: 127.0.0.1:{{}}\r\nX-Pad: {'a' * 40}\r\n"
    with serving(bundle, Quick) as s:
        with connect(s) as c:
            t0 = time.monotonic()
            closed = False
            for ch in head.format(s.port):
                try:
                    c.sendall(ch.encode())
                except OSError:  # reset by the server: closed
                    closed = True
                    break
                if time.monotonic() - t0 > 3:
                    break
                time.sleep(0.05)
            assert closed or closed_within(c, 1)
            assert time.monotonic() - t0 < 3


class Capped(ViewerServer):
    max_connections = 4
    request_timeout = 3.0


def test_concurrent_connections_are_capped(bundle):
    with serving(bundle, Capped) as s:
        base = threading.active_count()
        idle = [connect(s) for _ in range(4)]
        try:
            time.sleep(0.3)
            extra = [connect(s) for _ in range(12)]
            for c in extra:
                c.settimeout(2)
                assert c.recv(1024).startswith(b"HTTP/1.1 503")
                c.close()
            assert threading.active_count() <= base + 4
        finally:
            for c in idle:
                c.close()
        # the slots come back once the idle clients are gone
        deadline = time.monotonic() + 5
        while get(s, "/bundle/rig.json")[0] != 200:
            assert time.monotonic() < deadline
            time.sleep(0.1)


def test_a_client_hanging_up_mid_response_logs_no_traceback(bundle, capsys):
    big = bundle / "big.bin"
    big.write_bytes(b"\0" * (16 << 20))
    doc = json.loads((bundle / "rig.json").read_text())
    doc["buffer"]["uri"] = "big.bin"  # the viewer serves what rig.json names, valid or not
    (bundle / "rig.json").write_text(json.dumps(doc))
    with serving(bundle) as s:
        for _ in range(3):
            c = connect(s)
            c.sendall(f"GET /bundle/big.bin HTTP/1.1\r\nHost: 127.0.0.1:{s.port}\r\n\r\n".encode())
            c.recv(1024)
            # close with RST: the server's next send fails with a reset or a broken pipe
            c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            c.close()
        time.sleep(0.5)
        assert get(s, "/bundle/rig.json")[0] == 200
    err = capsys.readouterr().err
    assert "Traceback" not in err and "BrokenPipe" not in err and "ConnectionReset" not in err, err
