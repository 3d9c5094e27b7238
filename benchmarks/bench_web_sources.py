"""Web-source throughput against a local server on 127.0.0.1 with simulated latency.

Prints records/s of an Openverse search with content de-duplication (every
image downloaded) on a cold cache with 1 and 4 download threads, the same search
on a warm cache (a resumed run: nothing downloaded), and images/s of record
loading from the cache against bare ``decode_image`` on the same bytes.

Run: ``python benchmarks/bench_web_sources.py [--images 60] [--latency 0.03]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from humanoid_pose.images.sources.base import decode_image  # noqa: E402
from humanoid_pose.images.sources.http import HttpClient
from humanoid_pose.images.sources.http_settings import LOOPBACK_NETWORKS
from humanoid_pose.images.sources.openverse import OpenverseSource  # noqa: E402
from tests.fake_web import FakeWeb, image_reply, json_reply  # noqa: E402


def photo_like(seed: int) -> bytes:
    """A 640x480 JPEG with smooth structure (compresses like a photo, ~30-60 kB)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8)
    img = cv2.resize(small, (640, 480), interpolation=cv2.INTER_CUBIC)
    img = cv2.add(img, rng.integers(0, 12, size=img.shape, dtype=np.uint8))
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def serve(web: FakeWeb, n: int, latency: float) -> list[bytes]:
    images = [photo_like(i) for i in range(n)]
    results = [
        {
            "id": f"id-{i}",
            "url": web.url(f"/img/{i}.jpg"),
            "title": f"t{i}",
            "creator": "c",
            "license": "by",
            "license_version": "2.0",
            "foreign_landing_url": "https://x/",
            "attribution": "a",
            "width": 640,
            "height": 480,
            "filetype": "jpg",
        }
        for i in range(n)
    ]

    def api(q):
        page, size = int(q["page"]), int(q["page_size"])
        return json_reply(
            {
                "result_count": n,
                "page_count": -(-n // size),
                "page": page,
                "page_size": size,
                "results": results[(page - 1) * size : page * size],
            },
            delay=latency,
        )

    web.routes["/v1/images/"] = api
    for i, data in enumerate(images):
        web.routes[f"/img/{i}.jpg"] = [image_reply(data, "image/jpeg", delay=latency)]
    return images


def timed_search(web: FakeWeb, cache: Path, n: int, workers: int) -> tuple[float, list]:
    # The fake web is on loopback, which a client must be allowed to reach.
    client = HttpClient(cache, backoff=0.01, allowed_networks=LOOPBACK_NETWORKS)
    source = OpenverseSource(client, base_url=web.url("/v1/"), download_workers=workers)
    start = time.perf_counter()
    records = list(source.search("bench", limit=n))
    elapsed = time.perf_counter() - start
    assert len(records) == n, len(records)
    return elapsed, records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=60)
    parser.add_argument("--latency", type=float, default=0.03, help="per response [s]")
    args = parser.parse_args()
    n = args.images
    with FakeWeb() as web, tempfile.TemporaryDirectory() as tmp:
        images = serve(web, n, args.latency)
        mean_kb = np.mean([len(b) for b in images]) / 1024
        print(
            f"{n} JPEG images 640x480 (mean {mean_kb:.0f} kB), "
            f"{args.latency * 1000:.0f} ms latency per response, 127.0.0.1"
        )
        cold = {}
        for workers in (1, 4):
            cache = Path(tmp) / f"cache{workers}"
            cold[workers], records = timed_search(web, cache, n, workers)
            print(
                f"cold search, {workers} download thread(s): {cold[workers]:.2f} s "
                f"= {n / cold[workers]:.1f} records/s"
            )
        print(f"speed-up 4 threads vs 1: {cold[1] / cold[4]:.2f}x")
        hits_before = sum(web.hits.values())
        warm, records = timed_search(web, Path(tmp) / "cache4", n, 4)
        assert sum(web.hits.values()) == hits_before, "warm run downloaded something"
        print(
            f"warm search (resumed run, 0 requests): {warm:.3f} s = {n / warm:.0f} records/s"
            f" ({cold[1] / warm:.0f}x faster than cold, 1 thread)"
        )

        def best_of(fn, repeats=3):  # Shared cores: the best of a few runs.
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                fn()
                times.append(time.perf_counter() - start)
            return min(times)

        load = best_of(lambda: [r.load() for r in records])
        bare = best_of(lambda: [decode_image(data) for data in images])
        print(
            f"record.load() from cache: {n / load:.0f} images/s; bare decode_image: "
            f"{n / bare:.0f} images/s; ratio {bare / load:.2f}"
        )


if __name__ == "__main__":
    main()
