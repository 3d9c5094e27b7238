"""A scriptable HTTP server on 127.0.0.1 for the web-source tests (never off loopback).

Routes map a path to a list of :class:`Reply` (the n-th hit gets the n-th reply,
the last one repeats) or to a function of the query parameters returning a
Reply. Every hit is counted per path and logged with its query and headers, so
tests can assert retries, paging and cache reuse from the server's side.
"""

from __future__ import annotations

import json
import struct
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

import cv2
import numpy as np

LOOPBACK = "127.0.0.1"


@dataclass
class Reply:
    """One scripted answer.

    Attributes:
        status: HTTP status.
        body: Bytes sent.
        content_type: Content-Type header, or None to send none.
        headers: More headers.
        delay: Sleep before answering in [s] (for timeouts).
        content_length: "auto" sends the true length, None sends no header (body
            ends when the connection closes), an int sends that number (a lie
            when it differs from the body).
        trickle: Pause between 1 KiB pieces of the body in [s] (a slow server).
        chunked: Send the body with ``Transfer-Encoding: chunked`` (1 KiB chunks,
            no Content-Length).
    """

    status: int = 200
    body: bytes = b""
    content_type: str | None = "application/octet-stream"
    headers: dict[str, str] = field(default_factory=dict)
    delay: float = 0.0
    content_length: int | str | None = "auto"
    trickle: float = 0.0
    chunked: bool = False


def json_reply(value, **kw) -> Reply:
    return Reply(body=json.dumps(value).encode(), content_type="application/json", **kw)


def image_reply(data: bytes, mime: str = "image/png", **kw) -> Reply:
    return Reply(body=data, content_type=mime, **kw)


def make_image(seed: int, size: tuple[int, int] = (48, 64), ext: str = ".png") -> bytes:
    """A small random image, (height, width) = size, encoded with OpenCV."""
    rng = np.random.default_rng(seed)
    pixels = rng.integers(0, 256, size=(*size, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, pixels)
    assert ok
    return buf.tobytes()


def huge_header_png(width: int, height: int) -> bytes:
    """A valid small PNG whose IHDR claims width x height (a decompression bomb's header)."""
    data = bytearray(make_image(2, size=(4, 4)))
    assert data[12:16] == b"IHDR"
    ihdr = struct.pack(">II", width, height) + bytes(data[24:29])
    data[16:29] = ihdr
    data[29:33] = struct.pack(">I", zlib.crc32(b"IHDR" + ihdr) & 0xFFFFFFFF)
    return bytes(data)


def decoded(data: bytes) -> np.ndarray:
    """RGB pixels of encoded bytes (what a loader should return)."""
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]


Route = list[Reply] | Callable[[dict[str, str]], Reply]


class FakeWeb:
    """The server; use as a context manager. ``url(path)`` gives an absolute URL.

    Args:
        host: The loopback address to listen on (127.0.0.1, or another of 127/8 to
            play a second host the client must refuse).
    """

    def __init__(self, host: str = LOOPBACK) -> None:
        if not host.startswith("127."):
            raise ValueError(f"FakeWeb listens on loopback only. Got {host!r}.")
        self.host = host
        self.routes: dict[str, Route] = {}
        self.hits: Counter[str] = Counter()
        self.log: list[tuple[str, dict[str, str], dict[str, str]]] = []
        self._lock = threading.Lock()
        web = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.0"  # One request per connection; EOF ends a body.

            def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
                parts = urlsplit(self.path)
                query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
                reply = web._answer(parts.path, query, dict(self.headers))
                if reply.delay:
                    time.sleep(reply.delay)
                try:
                    self.send_response(reply.status)
                    if reply.content_type is not None:
                        self.send_header("Content-Type", reply.content_type)
                    if reply.chunked:
                        self.send_header("Transfer-Encoding", "chunked")
                    elif reply.content_length == "auto":
                        self.send_header("Content-Length", str(len(reply.body)))
                    elif reply.content_length is not None:
                        self.send_header("Content-Length", str(reply.content_length))
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    if reply.chunked:
                        for start in range(0, len(reply.body), 1024):
                            piece = reply.body[start : start + 1024]
                            self.wfile.write(b"%x\r\n%s\r\n" % (len(piece), piece))
                        self.wfile.write(b"0\r\n\r\n")
                    elif not reply.trickle:
                        self.wfile.write(reply.body)
                    for start in range(0, len(reply.body) if reply.trickle else 0, 1024):
                        self.wfile.write(reply.body[start : start + 1024])
                        self.wfile.flush()
                        time.sleep(reply.trickle)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # The client gave up (a cap or a timeout): expected.

            def log_message(self, *args) -> None:
                pass

        self._server = ThreadingHTTPServer((host, 0), Handler)
        self._server.daemon_threads = True
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )

    def _answer(self, path: str, query: dict[str, str], headers: dict[str, str]) -> Reply:
        with self._lock:
            n = self.hits[path]
            self.hits[path] += 1
            self.log.append((path, query, headers))
            route = self.routes.get(path)
        if route is None:
            return Reply(status=404, body=b"not found", content_type="text/plain")
        if callable(route):
            return route(query)
        return route[min(n, len(route) - 1)]

    def url(self, path: str) -> str:
        return f"http://{self.host}:{self.port}{path}"

    def __enter__(self) -> FakeWeb:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)


def closed_port() -> int:
    """A loopback port nobody listens on (bound, then released)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]
