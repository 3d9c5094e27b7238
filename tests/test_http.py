"""HttpClient against a local server on 127.0.0.1 (tests/fake_web.py); no internet."""

from __future__ import annotations

import gzip
import os
import pickle
import time
from datetime import UTC, datetime

import numpy as np
import pytest

from humanoid_pose.errors import (
    ContentTypeError,
    DisallowedSchemeError,
    HttpError,
    HttpStatusError,
    InvalidResponseError,
    InvalidUrlError,
    NetworkError,
    ResponseTooLargeError,
    SourceError,
    TooManyRedirectsError,
    UnknownNameError,
)
from humanoid_pose.images.sources.base import UnreadableImageError
from humanoid_pose.images.sources.http import HttpClient, WebImageLoader
from humanoid_pose.images.sources.http_cache import default_cache_dir
from humanoid_pose.images.sources.http_settings import (
    DEFAULT_USER_AGENT,
    LOOPBACK_NETWORKS,
    ClientSettings,
    parse_retry_after,
)
from tests.fake_web import (
    Reply,
    closed_port,
    decoded,
    huge_header_png,
    image_reply,
    json_reply,
    make_image,
)


def client(tmp_path, **kw) -> HttpClient:
    kw.setdefault("timeout", (1.0, 1.0))
    kw.setdefault("backoff", 0.01)
    kw.setdefault("max_retries", 2)
    kw.setdefault("allowed_networks", LOOPBACK_NETWORKS)  # The fake web on 127.0.0.1.
    return HttpClient(tmp_path / "cache", **kw)


PNG = make_image(1)


# ------------------------------------------------------------------ normal answers


def test_json_and_image_roundtrip(web, tmp_path):
    web.routes["/api"] = lambda q: json_reply({"q": q.get("q"), "page": q.get("page")})
    web.routes["/a.png"] = [image_reply(PNG)]
    c = client(tmp_path)
    assert c.get_json(web.url("/api"), {"q": "tree pose", "page": 2}) == {
        "q": "tree pose",
        "page": "2",
    }
    assert c.get_image_bytes(web.url("/a.png")) == PNG
    np.testing.assert_array_equal(c.get_image(web.url("/a.png")), decoded(PNG))
    _, _, headers = web.log[0]
    assert headers["User-Agent"] == DEFAULT_USER_AGENT
    assert DEFAULT_USER_AGENT.startswith("humanoid-pose/") and "http" in DEFAULT_USER_AGENT


# ---------------------------------------------------------------------------- retries


def test_retry_after_seconds_is_honoured(web, tmp_path):
    web.routes["/api"] = [
        Reply(status=429, content_type="text/plain", headers={"Retry-After": "1"}),
        json_reply({"ok": True}),
    ]
    c = client(tmp_path)
    start = time.monotonic()
    assert c.get_json(web.url("/api")) == {"ok": True}
    elapsed = time.monotonic() - start
    # backoff is 0.01 s, so only Retry-After explains a wait of about 1 s.
    assert 0.95 <= elapsed < 2.5, elapsed
    assert web.hits["/api"] == 2
    assert c.stats.retries == 1 and c.stats.waited == pytest.approx(1.0)


def test_retry_after_is_capped_by_max_wait(web, tmp_path):
    web.routes["/api"] = [
        Reply(status=503, content_type="text/plain", headers={"Retry-After": "3600"}),
        json_reply([1]),
    ]
    c = client(tmp_path, max_wait=0.2)
    start = time.monotonic()
    assert c.get_json(web.url("/api")) == [1]
    assert time.monotonic() - start < 1.0
    assert c.stats.waited == pytest.approx(0.2)


def test_parse_retry_after_forms(monkeypatch):
    import urllib3.util.retry

    now = datetime(2015, 10, 21, 7, 28, 0, tzinfo=UTC).timestamp()
    monkeypatch.setattr(urllib3.util.retry.time, "time", lambda: now)
    assert parse_retry_after("120") == 120.0
    assert parse_retry_after(" 120 ") == 120.0
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:30 GMT") == pytest.approx(30.0)
    assert parse_retry_after("Wed, 21 Oct 2015 07:00:00 GMT") == 0.0  # In the past.
    # RFC 9110's delay-seconds is whole and non-negative: the rest is unreadable.
    for bad in (None, "", "soon", "nan", "-5", "3.5", "1e400"):
        assert parse_retry_after(bad) is None


def test_retry_after_http_date_is_honoured(web, tmp_path):
    # An HTTP-date has whole seconds: 2 s ahead means a wait between 1 and 2 s.
    when = email_date(time.time() + 2)
    web.routes["/api"] = [
        Reply(status=429, content_type="text/plain", headers={"Retry-After": when}),
        json_reply({"ok": 1}),
    ]
    c = client(tmp_path)
    start = time.monotonic()
    c.get_json(web.url("/api"))
    assert 0.9 <= time.monotonic() - start < 2.6


def email_date(t: float) -> str:
    import email.utils

    return email.utils.formatdate(t, usegmt=True)


def test_500_then_success(web, tmp_path):
    web.routes["/a.png"] = [
        Reply(status=500, content_type="text/plain"),
        Reply(status=502, content_type="text/plain"),
        image_reply(PNG),
    ]
    c = client(tmp_path)
    assert c.get_image_bytes(web.url("/a.png")) == PNG
    assert web.hits["/a.png"] == 3


def test_persistent_500_gives_status_error_after_retries(web, tmp_path):
    web.routes["/api"] = [Reply(status=500, content_type="text/plain")]
    c = client(tmp_path, max_retries=2)
    with pytest.raises(HttpStatusError) as info:
        c.get_json(web.url("/api"))
    assert info.value.status == 500 and info.value.url == web.url("/api")
    assert "500" in str(info.value) and web.url("/api") in str(info.value)
    assert web.hits["/api"] == 3  # 1 + max_retries.


def test_client_errors_are_not_retried(web, tmp_path):
    c = client(tmp_path)
    with pytest.raises(HttpStatusError) as info:
        c.get_json(web.url("/missing"))
    assert info.value.status == 404
    assert web.hits["/missing"] == 1


def test_timeout_then_success(web, tmp_path):
    web.routes["/api"] = [
        Reply(delay=0.6, body=b"{}", content_type="application/json"),
        json_reply({"late": False}),
    ]
    c = client(tmp_path, timeout=(1.0, 0.2))
    assert c.get_json(web.url("/api")) == {"late": False}
    assert web.hits["/api"] == 2


def test_persistent_timeout_is_a_network_error(web, tmp_path):
    web.routes["/slow.png"] = [image_reply(PNG, delay=0.6)]
    c = client(tmp_path, timeout=(1.0, 0.15), max_retries=1)
    start = time.monotonic()
    with pytest.raises(NetworkError, match="timed out") as info:
        c.get_image_bytes(web.url("/slow.png"))
    assert info.value.status is None
    assert time.monotonic() - start < 1.5
    assert web.hits["/slow.png"] == 2


def test_connection_refused_is_a_source_error(tmp_path):
    url = f"http://127.0.0.1:{closed_port()}/api"
    c = client(tmp_path, max_retries=1)
    with pytest.raises(SourceError, match="connection failed") as info:
        c.get_json(url)
    assert isinstance(info.value, NetworkError) and info.value.url == url
    assert c.stats.requests == 2


# -------------------------------------------------------------------- bad responses


def test_truncated_transfer_is_retried_then_refused(web, tmp_path):
    # Content-Length promises the whole file; the connection closes after half.
    web.routes["/cut.png"] = [image_reply(PNG[: len(PNG) // 2], content_length=len(PNG))]
    c = client(tmp_path, max_retries=1)
    with pytest.raises(NetworkError, match="incomplete body"):
        c.get_image_bytes(web.url("/cut.png"))
    assert web.hits["/cut.png"] == 2
    assert not c.is_cached(web.url("/cut.png"), kind="image")


def test_truncated_image_file_is_unreadable(web, tmp_path):
    # The transfer is complete but the file itself is cut: decoding must refuse it.
    web.routes["/cut.png"] = [image_reply(PNG[: len(PNG) // 2])]
    with pytest.raises(UnreadableImageError):
        client(tmp_path).get_image(web.url("/cut.png"))


def test_html_served_as_an_image_is_refused(web, tmp_path):
    web.routes["/photo.jpg"] = [Reply(body=b"<html>login</html>", content_type="text/html")]
    web.routes["/vector.svg"] = [Reply(body=b"<svg/>", content_type="image/svg+xml")]
    web.routes["/none"] = [Reply(body=PNG, content_type=None)]
    c = client(tmp_path)
    for path in ("/photo.jpg", "/vector.svg", "/none"):
        with pytest.raises(ContentTypeError, match="not an image"):
            c.get_image_bytes(web.url(path))
        assert not c.is_cached(web.url(path), kind="image")
    assert web.hits["/photo.jpg"] == 1  # Not retried.


def test_api_must_answer_json(web, tmp_path):
    web.routes["/html"] = [Reply(body=b"<html></html>", content_type="text/html")]
    web.routes["/bad"] = [Reply(body=b"{not json", content_type="application/json")]
    web.routes["/ok"] = [Reply(body=b"[1]", content_type="application/vnd.api+json; charset=utf8")]
    c = client(tmp_path)
    with pytest.raises(ContentTypeError, match="not JSON"):
        c.get_json(web.url("/html"))
    with pytest.raises(InvalidResponseError, match="malformed JSON"):
        c.get_json(web.url("/bad"))
    assert not c.is_cached(web.url("/bad"), kind="json")
    assert c.get_json(web.url("/ok")) == [1]


def test_declared_oversize_is_refused_before_reading(web, tmp_path):
    web.routes["/big.png"] = [image_reply(PNG, content_length=10_000_000)]
    c = client(tmp_path, max_bytes=100_000)
    with pytest.raises(ResponseTooLargeError, match="Content-Length"):
        c.get_image_bytes(web.url("/big.png"))
    assert c.stats.bytes_downloaded == 0


def test_undeclared_oversize_stops_at_the_cap(web, tmp_path):
    # No Content-Length: only counting the bytes as they arrive catches it.
    body = make_image(3, size=(400, 400))  # Random pixels: PNG barely compresses them.
    assert len(body) > 300_000
    web.routes["/big.png"] = [image_reply(body, content_length=None)]
    c = client(tmp_path, max_bytes=100_000)
    with pytest.raises(ResponseTooLargeError, match="exceeds the cap"):
        c.get_image_bytes(web.url("/big.png"))
    assert c.stats.bytes_downloaded <= 100_000 + 64 * 1024
    assert not c.is_cached(web.url("/big.png"), kind="image")


def test_chunked_transfers_download_and_are_capped(web, tmp_path):
    big = make_image(3, size=(400, 400))
    web.routes["/a.png"] = [image_reply(PNG, chunked=True)]
    web.routes["/big.png"] = [image_reply(big, chunked=True)]
    c = client(tmp_path, max_bytes=100_000)
    assert c.get_image_bytes(web.url("/a.png")) == PNG
    with pytest.raises(ResponseTooLargeError, match="exceeds the cap"):
        c.get_image_bytes(web.url("/big.png"))


def test_content_length_that_understates_cannot_pass_the_cap(web, tmp_path):
    # A lying small Content-Length: the client reads only that many bytes, so what
    # it keeps is small (and, being a cut file, refused when decoded).
    web.routes["/lie.png"] = [image_reply(PNG, content_length=100)]
    c = client(tmp_path)
    data = c.get_image_bytes(web.url("/lie.png"))
    assert len(data) == 100
    with pytest.raises(UnreadableImageError):
        c.get_image(web.url("/lie.png"))


def test_gzip_bomb_stops_at_the_cap(web, tmp_path):
    # 50 MB of zeros gzip to about 50 kB: the cap counts decoded bytes.
    bomb = gzip.compress(bytes(50_000_000))
    assert len(bomb) < 100_000
    web.routes["/bomb.png"] = [image_reply(bomb, headers={"Content-Encoding": "gzip"})]
    c = client(tmp_path, max_bytes=1_000_000)
    with pytest.raises(ResponseTooLargeError, match="exceeds the cap"):
        c.get_image_bytes(web.url("/bomb.png"))
    assert c.stats.bytes_downloaded <= 1_000_000 + 64 * 1024


def test_slow_trickle_is_stopped_by_max_time(web, tmp_path):
    # Each piece arrives well within the read timeout; the whole body would not.
    web.routes["/slow.png"] = [image_reply(bytes(20 * 1024), trickle=0.05)]
    c = client(tmp_path, timeout=(1.0, 1.0), max_time=0.3)
    start = time.monotonic()
    with pytest.raises(NetworkError, match="max_time"):
        c.get_image_bytes(web.url("/slow.png"))
    assert time.monotonic() - start < 0.8
    assert web.hits["/slow.png"] == 1  # Not retried.


def test_pixel_cap_refuses_a_huge_header(web, tmp_path):
    # 9000 x 9000 is below Pillow's own bomb limits (89 Mpx warning, 179 Mpx error):
    # our cap must catch it; 50000 x 50000 trips Pillow's limit first, also refused.
    for side, msg in ((9_000, "81000000 px exceeds the cap"), (50_000, "decompression bomb")):
        bomb = huge_header_png(side, side)
        assert len(bomb) < 1000
        web.routes[f"/bomb{side}.png"] = [image_reply(bomb)]
        c = client(tmp_path, max_pixels=10_000_000)
        with pytest.raises(UnreadableImageError, match=msg):
            c.get_image(web.url(f"/bomb{side}.png"))


def test_pixel_cap_is_the_clients_setting(web, tmp_path):
    web.routes["/a.png"] = [image_reply(PNG)]  # 64 x 48 = 3072 px.
    with pytest.raises(UnreadableImageError, match="3072 px"):
        client(tmp_path, max_pixels=3000).get_image(web.url("/a.png"))


# -------------------------------------------------------------------------- redirects


@pytest.mark.parametrize("target", ["file:///etc/passwd", "ftp://127.0.0.1/x.png", "gopher://x"])
def test_redirect_to_a_disallowed_scheme_is_refused(web, tmp_path, target):
    web.routes["/r.png"] = [Reply(status=302, headers={"Location": target})]
    c = client(tmp_path)
    with pytest.raises(DisallowedSchemeError, match="not allowed") as info:
        c.get_image_bytes(web.url("/r.png"))
    assert info.value.url == target


def test_redirects_are_followed_within_allowed_schemes(web, tmp_path):
    web.routes["/r1"] = [Reply(status=301, headers={"Location": "/r2"})]
    web.routes["/r2"] = [Reply(status=307, headers={"Location": web.url("/a.png")})]
    web.routes["/a.png"] = [image_reply(PNG)]
    assert client(tmp_path).get_image_bytes(web.url("/r1")) == PNG
    assert [web.hits[p] for p in ("/r1", "/r2", "/a.png")] == [1, 1, 1]


def test_redirect_loop_stops(web, tmp_path):
    web.routes["/loop"] = [Reply(status=302, headers={"Location": "/loop"})]
    with pytest.raises(TooManyRedirectsError):
        client(tmp_path, max_redirects=3).get_image_bytes(web.url("/loop"))
    assert web.hits["/loop"] == 4


def test_https_only_client_refuses_http(web, tmp_path):
    with pytest.raises(DisallowedSchemeError, match="'http'"):
        client(tmp_path, allowed_schemes=("https",)).get_json(web.url("/api"))
    assert web.hits["/api"] == 0
    for url in ("file:///etc/passwd", "ftp://127.0.0.1/x", "not a url"):
        with pytest.raises(DisallowedSchemeError):
            client(tmp_path).get_image_bytes(url)
    for url in ("http:///nohost", "http://[::1"):
        with pytest.raises(InvalidUrlError):
            client(tmp_path).get_json(url)


# ------------------------------------------------------------------------------ cache


def test_cache_serves_a_new_client_without_downloading(web, tmp_path):
    web.routes["/api"] = lambda q: json_reply({"page": q["page"]})
    web.routes["/a.png"] = [image_reply(PNG)]
    first = client(tmp_path)
    first.get_json(web.url("/api"), {"page": 1, "q": "x"})
    first.get_image_bytes(web.url("/a.png"))
    # A "new run": a fresh client on the same cache directory.
    second = client(tmp_path)
    # Parameter order does not matter for the key.
    assert second.get_json(web.url("/api"), {"q": "x", "page": 1}) == {"page": "1"}
    assert second.get_image_bytes(web.url("/a.png")) == PNG
    assert web.hits["/api"] == 1 and web.hits["/a.png"] == 1
    assert second.stats.cache_hits == 2 and second.stats.requests == 0
    # Other parameters are another page.
    assert second.get_json(web.url("/api"), {"q": "x", "page": 2}) == {"page": "2"}
    assert web.hits["/api"] == 2
    leftovers = [p for p in (tmp_path / "cache").rglob("*") if p.name.startswith(".")]
    assert leftovers == []


def test_interrupted_cache_write_leaves_no_entry(web, tmp_path, monkeypatch):
    web.routes["/a.png"] = [image_reply(PNG)]
    c = client(tmp_path)

    def crash(src, dst):
        raise KeyboardInterrupt  # Ctrl-C between writing the temp file and renaming it.

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        c.get_image_bytes(web.url("/a.png"))
    monkeypatch.undo()
    files = [p for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert files == []  # Neither a partial entry nor the temp file.
    assert client(tmp_path).get_image_bytes(web.url("/a.png")) == PNG
    assert web.hits["/a.png"] == 2


def test_json_max_age_refetches_old_pages_only(web, tmp_path):
    web.routes["/api"] = lambda q: json_reply({"n": len(web.log)})
    c = client(tmp_path, json_max_age=3600)
    assert c.get_json(web.url("/api")) == {"n": 1}
    assert c.get_json(web.url("/api")) == {"n": 1}  # Fresh: from the cache.
    (entry,) = [p for p in (tmp_path / "cache" / "json").rglob("*") if p.is_file()]
    old = time.time() - 7200
    os.utime(entry, (old, old))
    assert c.get_json(web.url("/api")) == {"n": 2}
    os.utime(entry, (old, old))
    assert client(tmp_path).get_json(web.url("/api")) == {"n": 2}  # Default: never expires.
    assert web.hits["/api"] == 2


def test_corrupt_cached_json_is_fetched_again(web, tmp_path):
    web.routes["/api"] = [json_reply({"v": 1})]
    c = client(tmp_path)
    c.get_json(web.url("/api"))
    (entry,) = [p for p in (tmp_path / "cache" / "json").rglob("*") if p.is_file()]
    entry.write_bytes(b"{garbage")
    assert client(tmp_path).get_json(web.url("/api")) == {"v": 1}
    assert web.hits["/api"] == 2


def test_permanent_image_failures_are_remembered_transient_ones_not(web, tmp_path):
    web.routes["/page.jpg"] = [Reply(body=b"<html></html>", content_type="text/html")]
    web.routes["/gone.jpg"] = [Reply(status=404, content_type="text/plain")]
    web.routes["/busy.jpg"] = [Reply(status=503, content_type="text/plain")]
    first = client(tmp_path, max_retries=0)
    for path, error in (
        ("/page.jpg", ContentTypeError),
        ("/gone.jpg", HttpStatusError),
        ("/busy.jpg", HttpStatusError),
    ):
        with pytest.raises(error):
            first.get_image_bytes(web.url(path))
    # The next run does not ask again for what cannot change...
    second = client(tmp_path, max_retries=0)
    with pytest.raises(ContentTypeError, match="remembered") as info:
        second.get_image_bytes(web.url("/page.jpg"))
    assert info.value.url == web.url("/page.jpg")
    with pytest.raises(HttpStatusError, match="remembered") as info:
        second.get_image_bytes(web.url("/gone.jpg"))
    assert info.value.status == 404
    # ...but retries what may have been passing trouble.
    with pytest.raises(HttpStatusError):
        second.get_image_bytes(web.url("/busy.jpg"))
    assert [web.hits[p] for p in ("/page.jpg", "/gone.jpg", "/busy.jpg")] == [1, 1, 2]
    assert second.forget_failures() == 2
    with pytest.raises(ContentTypeError):
        second.get_image_bytes(web.url("/page.jpg"))
    assert web.hits["/page.jpg"] == 2
    off = client(tmp_path, max_retries=0, cache_failures=False)
    off.forget_failures()
    for _ in range(2):
        with pytest.raises(ContentTypeError):
            off.get_image_bytes(web.url("/page.jpg"))
    assert web.hits["/page.jpg"] == 4


def test_no_cache_dir_always_downloads(web, tmp_path):
    web.routes["/a.png"] = [image_reply(PNG)]
    c = HttpClient(None, backoff=0.01, allowed_networks=LOOPBACK_NETWORKS)
    c.get_image_bytes(web.url("/a.png"))
    c.get_image_bytes(web.url("/a.png"))
    assert web.hits["/a.png"] == 2 and c.cache_dir is None
    assert not c.is_cached(web.url("/a.png"), kind="image")


def test_default_cache_dir_follows_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path))
    assert default_cache_dir() == tmp_path / "web"
    monkeypatch.delenv("HUMANOID_POSE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "humanoid-pose" / "web"


# ----------------------------------------------------------------- pickling, settings


def test_client_and_loader_pickle_and_load(web, tmp_path):
    web.routes["/a.png"] = [image_reply(PNG)]
    c = client(tmp_path)
    clone = pickle.loads(pickle.dumps(c))
    assert clone.settings == c.settings and clone is not c
    loader = pickle.loads(pickle.dumps(WebImageLoader(web.url("/a.png"), c.settings)))
    np.testing.assert_array_equal(loader(), decoded(PNG))
    assert loader.fetch_bytes() == PNG
    assert web.hits["/a.png"] == 1  # The loader's client shares the disk cache.


def test_errors_pickle_with_their_fields():
    err = pickle.loads(pickle.dumps(HttpStatusError("http://x/", "Not Found", 404)))
    assert isinstance(err, HttpError) and isinstance(err, SourceError)
    assert (err.url, err.reason, err.status) == ("http://x/", "Not Found", 404)
    assert str(err) == "Not Found (HTTP 404 from http://x/)"


@pytest.mark.parametrize(
    "kw",
    [
        {"timeout": 0},
        {"timeout": (1.0, -1.0)},
        {"timeout": (1.0, 2.0, 3.0)},
        {"max_retries": -1},
        {"max_bytes": 0},
        {"max_pixels": -5},
        {"backoff": float("nan")},
        {"allowed_schemes": ()},
        {"user_agent": "  "},
        {"max_time": 0},
        {"json_max_age": -1.0},
    ],
)
def test_bad_settings_raise_value_error(kw):
    with pytest.raises(ValueError):
        ClientSettings(**kw)


def test_unknown_scheme_lists_the_choices():
    with pytest.raises(UnknownNameError, match="http, https"):
        HttpClient(None, allowed_schemes=("http", "ftp"))
    with pytest.raises(UnknownNameError, match="image, json"):
        HttpClient(None).is_cached("http://x/", kind="video")


def test_scalar_timeout_means_both():
    assert ClientSettings(timeout=3).timeout == (3.0, 3.0)
