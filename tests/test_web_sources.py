"""Openverse and Wikimedia sources against API-shaped JSON on 127.0.0.1; no internet."""

from __future__ import annotations

import logging
import math
import pickle
import random
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
import pytest

from humanoid_pose.errors import (
    ContentTypeError,
    HttpStatusError,
    InvalidQueryError,
    InvalidResponseError,
    NetworkError,
    SourceError,
    UnknownNameError,
)
from humanoid_pose.images.sources import ImageRecord, ImageSource, content_hash, get_source
from humanoid_pose.images.sources.http import HttpClient, WebImageLoader
from humanoid_pose.images.sources.http_settings import LOOPBACK_NETWORKS
from humanoid_pose.images.sources.openverse import OpenverseSource, format_licence
from humanoid_pose.images.sources.wikimedia import WikimediaApiError, WikimediaSource, strip_html
from tests.fake_web import (
    FakeWeb,
    Reply,
    closed_port,
    decoded,
    huge_header_png,
    image_reply,
    json_reply,
    make_image,
)


def fast_client(tmp_path, **kw) -> HttpClient:
    kw.setdefault("timeout", (1.0, 1.0))
    kw.setdefault("backoff", 0.01)
    kw.setdefault("max_retries", 1)
    kw.setdefault("allowed_networks", LOOPBACK_NETWORKS)  # The fake web on 127.0.0.1.
    return HttpClient(tmp_path / "cache", **kw)


def page_of(items, page: int, size: int):
    return items[(page - 1) * size : page * size]


# ------------------------------------------------------------------------- openverse

N_RESULTS = 12
PAGE_SIZE = 4
IMAGES = {i: make_image(100 + i) for i in range(N_RESULTS)}
IMAGES[5] = IMAGES[2]  # Different URL, same bytes.


def openverse_result(web: FakeWeb, i: int) -> dict:
    r = {
        "id": f"uuid-{i:02d}",
        "title": f"Person {i}",
        "url": web.url(f"/img/{i}.png"),
        "creator": f"Creator {i}",
        "creator_url": f"https://example.org/c{i}",
        "license": "by",
        "license_version": "2.0",
        "license_url": "https://creativecommons.org/licenses/by/2.0/",
        "foreign_landing_url": f"https://example.org/photo/{i}",
        "provider": "flickr",
        "attribution": f'"Person {i}" by Creator {i} is licensed under CC BY 2.0.',
        "width": 64,
        "height": 48,
        "filetype": "png",
    }
    if i == 3:
        r["url"] = web.url("/img/1.png")  # Same URL as result 1.
    if i == 8:
        r["filetype"] = "svg"
    if i == 9:
        r.update(license="cc0", license_version="1.0", attribution="", creator="")
    if i == 10:
        r.update(width=100_000, height=100_000)
    return r


def serve_openverse(web: FakeWeb, n: int = N_RESULTS, refuse_after: int | None = None) -> None:
    results = [openverse_result(web, i) for i in range(n)]
    page_count = math.ceil(n / PAGE_SIZE)

    def images(query):
        page, size = int(query.get("page", 1)), int(query["page_size"])
        if refuse_after is not None and page > refuse_after:
            return Reply(status=401, content_type="application/json", body=b"{}")
        return json_reply(
            {
                "result_count": n,
                "page_count": page_count,
                "page_size": size,
                "page": page,
                "results": page_of(results, page, size),
            }
        )

    web.routes["/v1/images/"] = images
    for i, data in IMAGES.items():
        web.routes[f"/img/{i}.png"] = [image_reply(data)]
    web.routes["/img/7.png"] = [Reply(body=b"<html>gone</html>", content_type="text/html")]


def openverse(web, tmp_path, **kw) -> OpenverseSource:
    kw.setdefault("page_size", PAGE_SIZE)
    return OpenverseSource(fast_client(tmp_path), base_url=web.url("/v1/"), **kw)


@pytest.mark.parametrize("workers", [1, 3])
def test_openverse_pages_to_the_limit_and_deduplicates(web, tmp_path, caplog, workers):
    serve_openverse(web)
    source = openverse(web, tmp_path, download_workers=workers)
    assert isinstance(source, ImageSource) and source.name == "openverse"
    with caplog.at_level(logging.INFO):
        records = list(source.search("tree pose", limit=100))
    # 12 results minus: 3 (same URL as 1), 5 (same bytes as 2), 7 (HTML), 8 (SVG),
    # 10 (over the pixel cap).
    assert [r.id for r in records] == [f"uuid-{i:02d}" for i in (0, 1, 2, 4, 6, 9, 11)]
    assert len({r.url for r in records}) == len(records)
    hashes = [r.metadata["bytes_sha256"] for r in records]
    assert all("content_hash" not in r.metadata for r in records)  # The db hashes pixels.
    assert len(set(hashes)) == len(records)
    assert hashes[1] == content_hash(IMAGES[1])
    assert web.hits["/v1/images/"] == 3  # All pages, each once.
    # Every page was asked with the query, its number and the page size.
    pages = [q for p, q, _ in web.log if p == "/v1/images/"]
    assert [(q["q"], q["page"], q["page_size"]) for q in pages] == [
        ("tree pose", str(p), str(PAGE_SIZE)) for p in (1, 2, 3)
    ]
    assert pages[0]["category"] == "photograph"
    assert "text/html" in caplog.text and "same content as" in caplog.text
    assert "svg" in caplog.text and "over the cap" in caplog.text


@pytest.mark.parametrize("workers", [1, 4])
def test_openverse_stops_requesting_pages_at_the_limit(web, tmp_path, workers):
    serve_openverse(web)
    records = list(openverse(web, tmp_path, download_workers=workers).search("x", limit=3))
    assert [r.id for r in records] == ["uuid-00", "uuid-01", "uuid-02"]
    assert web.hits["/v1/images/"] == 1
    # Nothing past the limit was downloaded, even with threads fetching ahead.
    assert sorted(p for p in web.hits if p.startswith("/img/")) == [
        "/img/0.png",
        "/img/1.png",
        "/img/2.png",
    ]
    assert list(openverse(web, tmp_path).search("tree pose", limit=0)) == []


def test_openverse_licence_and_attribution_on_every_record(web, tmp_path):
    serve_openverse(web)
    records = list(openverse(web, tmp_path).search("tree pose", limit=100))
    for r in records:
        assert r.source == "openverse" and r.url and r.url.startswith("http://127.0.0.1:")
        assert r.licence in ("CC BY 2.0", "CC0 1.0")
        assert r.attribution
        assert r.metadata["title"] and r.metadata["landing_page"]
        assert r.provenance()["licence"] == r.licence
    by_id = {r.id: r for r in records}
    assert by_id["uuid-01"].attribution == '"Person 1" by Creator 1 is licensed under CC BY 2.0.'
    # Without the API's line, one is built, with the landing page.
    assert by_id["uuid-09"].licence == "CC0 1.0"
    assert by_id["uuid-09"].attribution == (
        '"Person 9" is licensed under CC0 1.0. Source: https://example.org/photo/9'
    )


def test_openverse_loader_returns_the_pixels_from_the_cache(web, tmp_path):
    serve_openverse(web)
    records = list(openverse(web, tmp_path).search("tree pose", limit=2))
    hits_before = web.hits.copy()
    for r, i in zip(records, (0, 1)):
        loader = pickle.loads(pickle.dumps(r.loader))  # Crosses a process pool.
        np.testing.assert_array_equal(loader(), decoded(IMAGES[i]))
        np.testing.assert_array_equal(r.load(), decoded(IMAGES[i]))
    assert web.hits == hits_before  # Fetched once, during the search.


def test_openverse_interrupted_search_resumes_from_the_cache(web, tmp_path):
    serve_openverse(web)
    # One download thread, so "killed after two records" means exactly that.
    it = openverse(web, tmp_path, download_workers=1).search("tree pose", limit=100)
    first = [next(it), next(it)]  # The run is killed here.
    del it
    assert web.hits["/v1/images/"] == 1
    # A new process: new source, new client, same cache directory.
    again = list(openverse(web, tmp_path).search("tree pose", limit=100))
    assert [r.id for r in again[:2]] == [r.id for r in first]
    assert web.hits["/v1/images/"] == 3  # Page 1 from the cache, 2 and 3 fetched.
    for i in (0, 1, 2, 4, 6, 9, 11):
        assert web.hits[f"/img/{i}.png"] == 1, i
    # A third run downloads nothing at all.
    before = sum(web.hits.values())
    third = list(openverse(web, tmp_path).search("tree pose", limit=100))
    assert [r.id for r in third] == [r.id for r in again]
    assert sum(web.hits.values()) == before


def test_closing_a_search_midway_stops_its_download_threads(web, tmp_path):
    serve_openverse(web)
    it = openverse(web, tmp_path, download_workers=4).search("x", limit=100)
    assert next(it).id == "uuid-00"
    it.close()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and any(
        t.name.startswith("humanoid-pose-fetch") for t in threading.enumerate()
    ):
        time.sleep(0.02)
    assert not any(t.name.startswith("humanoid-pose-fetch") for t in threading.enumerate())
    with pytest.raises(ValueError, match="download_workers"):
        OpenverseSource(HttpClient(None), download_workers=0)


def test_openverse_skips_an_image_whose_header_is_over_the_pixel_cap(web, tmp_path, caplog):
    # The API says 64x48; the file's header says 9000x9000 (a decompression bomb).
    serve_openverse(web, n=3)
    web.routes["/img/1.png"] = [image_reply(huge_header_png(9000, 9000))]
    source = openverse(web, tmp_path)
    source.client = fast_client(tmp_path, max_pixels=10_000_000)
    with caplog.at_level(logging.WARNING):
        records = list(source.search("x", limit=5))
    assert [r.id for r in records] == ["uuid-00", "uuid-02"]
    assert "81000000 px exceeds the cap" in caplog.text


def test_openverse_without_content_dedup_downloads_nothing_in_the_iterator(web, tmp_path):
    serve_openverse(web)
    records = list(openverse(web, tmp_path, dedupe_content=False).search("x", limit=100))
    # URL duplicates still go; same-content and HTML records stay (caught later).
    assert [r.id for r in records] == [f"uuid-{i:02d}" for i in (0, 1, 2, 4, 5, 6, 7, 9, 11)]
    assert not any(p.startswith("/img/") for p in web.hits)
    html_record = next(r for r in records if r.id == "uuid-07")
    with pytest.raises(ContentTypeError) as info:
        html_record.load()
    assert isinstance(info.value, SourceError)  # What the extraction stage logs as a skip.


def test_openverse_stops_quietly_when_deep_pages_are_refused(web, tmp_path, caplog):
    serve_openverse(web, refuse_after=1)
    with caplog.at_level(logging.WARNING):
        records = list(openverse(web, tmp_path).search("x", limit=100))
    assert [r.id for r in records] == ["uuid-00", "uuid-01", "uuid-02"]
    assert "refused page 2" in caplog.text


def test_openverse_first_page_failure_is_a_source_error(web, tmp_path):
    web.routes["/v1/images/"] = [Reply(status=403, content_type="application/json")]
    with pytest.raises(HttpStatusError) as info:
        list(openverse(web, tmp_path).search("x", limit=5))
    assert info.value.status == 403
    web.routes["/v2/images/"] = [json_reply({"detail": "no results key"})]
    source = OpenverseSource(fast_client(tmp_path), base_url=web.url("/v2"))
    with pytest.raises(InvalidResponseError, match="results"):
        list(source.search("x", limit=5))


def test_openverse_api_retries_429_then_pages(web, tmp_path):
    serve_openverse(web, n=2)
    ok = web.routes["/v1/images/"]
    calls = []

    def flaky(query):
        calls.append(query)
        if len(calls) == 1:
            return Reply(status=429, content_type="text/plain", headers={"Retry-After": "0.3"})
        return ok(query)

    web.routes["/v1/images/"] = flaky
    records = list(openverse(web, tmp_path).search("x", limit=5))
    assert len(records) == 2 and len(calls) == 2


def test_openverse_failing_network_is_a_source_error(tmp_path):
    source = OpenverseSource(
        fast_client(tmp_path), base_url=f"http://127.0.0.1:{closed_port()}/v1/"
    )
    with pytest.raises(NetworkError, match="connection failed"):
        list(source.search("tree pose", limit=5))


def test_openverse_bad_arguments():
    with pytest.raises(UnknownNameError, match="all-cc, commercial"):
        OpenverseSource(HttpClient(None), license_type="free")
    with pytest.raises(UnknownNameError, match="photograph"):
        OpenverseSource(HttpClient(None), category="photo")
    with pytest.raises(ValueError, match="page_size"):
        OpenverseSource(HttpClient(None), page_size=500)
    with pytest.raises(ValueError, match="either"):
        OpenverseSource(HttpClient(None), cache_dir="/tmp/x")
    source = OpenverseSource(HttpClient(None))
    for query, limit in (("", 3), ("  ", 3), (None, 3), ("x", -1), ("x", 2.5), ("x", True)):
        with pytest.raises(InvalidQueryError):
            source.search(query, limit)


@pytest.mark.parametrize(
    ("code", "version", "expected"),
    [
        ("by", "2.0", "CC BY 2.0"),
        ("by-nc-sa", "4.0", "CC BY-NC-SA 4.0"),
        ("cc0", "1.0", "CC0 1.0"),
        ("pdm", "1.0", "Public Domain Mark 1.0"),
        ("BY-SA", None, "CC BY-SA"),
        (None, "2.0", "unknown"),
        ("", "", "unknown"),
    ],
)
def test_format_licence(code, version, expected):
    assert format_licence(code, version) == expected


def test_get_source_builds_web_sources(tmp_path):
    ov = get_source("openverse", cache_dir=tmp_path, base_url="http://127.0.0.1:1/v1/")
    wm = get_source("wikimedia", cache_dir=tmp_path, api_url="http://127.0.0.1:1/w/api.php")
    assert isinstance(ov, OpenverseSource) and isinstance(wm, WikimediaSource)
    assert ov.client.cache_dir == tmp_path and wm.client.cache_dir == tmp_path


# ------------------------------------------------------------------------- wikimedia


def commons_page(web: FakeWeb, index: int, name: str, **info) -> dict:
    base = {
        "url": web.url(f"/orig/{name}"),
        "descriptionurl": f"https://commons.wikimedia.org/wiki/File:{name}",
        "mime": "image/jpeg",
        "size": 1000,
        "width": 4000,
        "height": 3000,
        "thumburl": web.url(f"/thumb/{name}.jpg"),
        "thumbwidth": 64,
        "thumbheight": 48,
        "extmetadata": {
            "LicenseShortName": {"value": "CC BY-SA 4.0", "source": "commons-desc-page"},
            "Artist": {
                "value": f'<a href="//commons.wikimedia.org/wiki/User:A{index}">'
                f"Ann <b>Smith</b> &amp; co {index}</a>"
            },
            "Credit": {"value": '<span class="int-own-work">Own work</span>'},
            "LicenseUrl": {"value": "https://creativecommons.org/licenses/by-sa/4.0"},
        },
    }
    base.update(info)
    return {
        "pageid": 1000 + index,
        "ns": 6,
        "title": f"File:{name}",
        "index": index,
        "imageinfo": [base],
    }


def serve_commons(web: FakeWeb):
    pages = [
        commons_page(web, 1, "a.jpg"),
        commons_page(web, 2, "clip.webm", mime="video/webm"),
        commons_page(web, 3, "doc.pdf", mime="application/pdf"),
        commons_page(web, 4, "b.svg", mime="image/svg+xml"),  # Through its PNG thumbnail.
        commons_page(web, 5, "c.png", mime="image/png", thumburl=None),  # Original.
        commons_page(web, 6, "d.svg", mime="image/svg+xml", thumburl=None),  # No raster.
        commons_page(web, 7, "e.jpg", extmetadata={}),  # No licence metadata.
        commons_page(web, 8, "f.jpg"),
        commons_page(web, 9, "a_copy.jpg"),  # Same bytes as a.jpg.
    ]
    pages[4]["imageinfo"][0].update(width=64, height=48)
    batch = 4

    def api(query):
        assert query["action"] == "query" and query["generator"] == "search"
        assert query["gsrnamespace"] == "6" and query["formatversion"] == "2"
        assert query["prop"] == "imageinfo" and "extmetadata" in query["iiprop"]
        offset = int(query.get("gsroffset", 0))
        chunk = pages[offset : offset + batch]
        random.Random(offset).shuffle(chunk)  # The API does not order pages.
        answer = {"batchcomplete": True, "query": {"pages": chunk}}
        if offset + batch < len(pages):
            answer["continue"] = {"gsroffset": offset + batch, "continue": "gsroffset||"}
        return json_reply(answer)

    web.routes["/w/api.php"] = api
    images = {name: make_image(200 + i) for i, name in enumerate("abcef")}
    for name in "aef":
        web.routes[f"/thumb/{name}.jpg.jpg"] = [image_reply(images[name], "image/png")]
    web.routes["/thumb/a_copy.jpg.jpg"] = [image_reply(images["a"], "image/png")]
    web.routes["/thumb/b.svg.jpg"] = [image_reply(images["b"], "image/png")]
    web.routes["/orig/c.png"] = [image_reply(images["c"], "image/png")]
    return images


def wikimedia(web, tmp_path, **kw) -> WikimediaSource:
    return WikimediaSource(fast_client(tmp_path), api_url=web.url("/w/api.php"), **kw)


def test_wikimedia_pages_with_continue_and_keeps_only_images(web, tmp_path, caplog):
    images = serve_commons(web)
    source = wikimedia(web, tmp_path, thumb_width=64)
    assert isinstance(source, ImageSource) and source.name == "wikimedia"
    with caplog.at_level(logging.INFO):
        records = list(source.search("tree pose", limit=50))
    assert [r.id for r in records] == [
        "File:a.jpg",
        "File:b.svg",
        "File:c.png",
        "File:e.jpg",
        "File:f.jpg",
    ]
    offsets = [q.get("gsroffset") for p, q, _ in web.log if p == "/w/api.php"]
    assert offsets == [None, "4", "8"]
    first = web.log[0][1]
    assert first["gsrsearch"] == "tree pose filetype:bitmap" and first["iiurlwidth"] == "64"
    assert "video/webm is not an image" in caplog.text
    assert "application/pdf is not an image" in caplog.text
    assert "without a raster thumbnail" in caplog.text
    assert "same content as" in caplog.text
    by_id = {r.id: r for r in records}
    assert by_id["File:b.svg"].url.endswith("/thumb/b.svg.jpg")  # SVG via its thumbnail.
    assert by_id["File:c.png"].url.endswith("/orig/c.png")
    np.testing.assert_array_equal(by_id["File:c.png"].load(), decoded(images["c"]))


def test_wikimedia_licence_and_attribution(web, tmp_path):
    serve_commons(web)
    records = list(wikimedia(web, tmp_path).search("tree pose", limit=50))
    for r in records:
        assert r.source == "wikimedia" and r.licence and r.attribution
        assert "via Wikimedia Commons" in r.attribution
        assert "<" not in r.attribution and "&amp;" not in r.attribution
    a = records[0]
    assert a.licence == "CC BY-SA 4.0"
    assert a.attribution == (
        "Ann Smith & co 1 (Own work), CC BY-SA 4.0, via Wikimedia Commons: "
        "https://commons.wikimedia.org/wiki/File:a.jpg"
    )
    assert a.metadata["artist"] == "Ann Smith & co 1" and a.metadata["mime"] == "image/jpeg"
    e = next(r for r in records if r.id == "File:e.jpg")
    assert e.licence == "unknown" and e.attribution.startswith("Unknown author, unknown")


def test_wikimedia_limit_stops_batches_and_cache_resumes(web, tmp_path):
    serve_commons(web)
    records = list(wikimedia(web, tmp_path).search("tree pose", limit=2))
    assert [r.id for r in records] == ["File:a.jpg", "File:b.svg"]
    assert web.hits["/w/api.php"] == 1
    again = list(wikimedia(web, tmp_path).search("tree pose", limit=2))
    assert [r.id for r in again] == ["File:a.jpg", "File:b.svg"]
    assert web.hits["/w/api.php"] == 1 and web.hits["/thumb/a.jpg.jpg"] == 1


def test_wikimedia_original_files_only_when_no_thumbnails(web, tmp_path):
    serve_commons(web)
    source = wikimedia(web, tmp_path, thumb_width=None, dedupe_content=False, search_filter=None)
    records = list(source.search("tree pose", limit=50))
    assert web.log[0][1]["gsrsearch"] == "tree pose"
    # The SVGs have no decodable original; the 4000x3000 JPEGs go by their originals.
    assert "File:b.svg" not in {r.id for r in records}
    assert all("/orig/" in r.url for r in records)
    assert "iiurlwidth" not in web.log[0][1]


def test_wikimedia_api_error_and_bad_shapes(web, tmp_path):
    web.routes["/w/api.php"] = [json_reply({"error": {"code": "maxlag", "info": "lagged"}})]
    with pytest.raises(WikimediaApiError, match="maxlag") as info:
        list(wikimedia(web, tmp_path).search("x", limit=3))
    assert isinstance(info.value, SourceError) and info.value.info == "lagged"
    assert pickle.loads(pickle.dumps(info.value)).code == "maxlag"
    web.routes["/w2/api.php"] = [json_reply({"query": {"pages": {"12": {}}}})]
    source = WikimediaSource(fast_client(tmp_path), api_url=web.url("/w2/api.php"))
    with pytest.raises(InvalidResponseError, match="formatversion=2"):
        list(source.search("x", limit=3))
    web.routes["/w3/api.php"] = [json_reply({"batchcomplete": True})]  # No results at all.
    source = WikimediaSource(fast_client(tmp_path), api_url=web.url("/w3/api.php"))
    assert list(source.search("nothing matches", limit=3)) == []


def test_wikimedia_failing_network_is_a_source_error(tmp_path):
    source = WikimediaSource(
        fast_client(tmp_path), api_url=f"http://127.0.0.1:{closed_port()}/w/api.php"
    )
    with pytest.raises(SourceError, match="connection failed"):
        list(source.search("tree pose", limit=3))


def test_wikimedia_bad_arguments():
    for kw in ({"thumb_width": 0}, {"thumb_width": 2.5}, {"batch_size": 51}):
        with pytest.raises(ValueError):
            WikimediaSource(HttpClient(None), **kw)
    with pytest.raises(InvalidQueryError):
        WikimediaSource(HttpClient(None)).search("", 3)


def test_strip_html():
    assert strip_html('<a href="x">Jane <i>Doe</i></a>\n &amp; <br/> Co') == "Jane Doe & Co"
    assert strip_html("plain") == "plain" and strip_html(None) == ""
    assert strip_html("&lt;b&gt;") == "<b>"  # Entities decoded once, not twice.


# -------------------------------------------------------------- across processes


def _load_in_worker(record: ImageRecord) -> tuple[int, tuple[int, ...]]:
    import os

    return os.getpid(), record.load().shape


def test_records_load_in_a_spawned_worker(web, tmp_path):
    serve_openverse(web, n=2)
    records = list(openverse(web, tmp_path, dedupe_content=False).search("x", limit=2))
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(_load_in_worker, records))
    assert [shape for _, shape in results] == [(48, 64, 3), (48, 64, 3)]
    assert all(isinstance(r.loader, WebImageLoader) for r in records)
    # The worker built its own client and downloaded each image once, into the cache
    # the parent shares.
    assert web.hits["/img/0.png"] == 1 and web.hits["/img/1.png"] == 1
    assert all(fast_client(tmp_path).is_cached(r.url, kind="image") for r in records)


@pytest.mark.parametrize("module", ["http", "openverse", "wikimedia"])
def test_all_names_resolve(module):
    import importlib

    mod = importlib.import_module(f"humanoid_pose.images.sources.{module}")
    for name in mod.__all__:
        assert hasattr(mod, name), f"{module}.__all__ lists missing {name!r}"
