"""Hostile and odd inputs (issue 15): each test is the attack or the odd input itself.

Web tests run against servers on loopback only (tests/fake_web.py and the raw drip
servers below); no request ever leaves this machine: the private and link-local
targets are refused before any connection is made, which the tests check by time.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from humanoid_pose.errors import HttpError, NetworkError, SourceError
from humanoid_pose.images.detection import PoseDetection
from humanoid_pose.images.extraction import extract_poses
from humanoid_pose.images.posedb import PoseDatabase, PoseDatabaseError, StoredResult
from humanoid_pose.images.sources.base import UnreadableImageError
from humanoid_pose.images.sources.coco import COCO_KEYPOINTS, CocoKeypointSource
from humanoid_pose.images.sources.folder import FileLoader, LocalFolderSource
from humanoid_pose.images.sources.http import HttpClient, WebImageLoader
from humanoid_pose.images.sources.http_settings import ClientSettings
from tests.fake_web import FakeWeb, Reply, image_reply, json_reply, make_image

PNG = make_image(7)
ONLY_127_0_0_1 = ("127.0.0.1/32",)  # What a test allows: that one loopback address.


def loopback_client(tmp_path, **kw) -> HttpClient:
    """A client allowed to reach 127.0.0.1 (the tests' servers), nothing else private."""
    kw.setdefault("timeout", (1.0, 1.0))
    kw.setdefault("backoff", 0.01)
    kw.setdefault("max_retries", 1)
    return HttpClient(tmp_path / "cache", allowed_networks=ONLY_127_0_0_1, **kw)


def call_with_deadline(fn, seconds: float):
    """Run fn() in a thread; fail (instead of hanging) if it is still running after seconds."""
    result: dict = {}

    def run() -> None:
        try:
            result["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 (handed to the test)
            result["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    start = time.monotonic()
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        pytest.fail(f"still waiting after {seconds} s")
    return result, time.monotonic() - start


# ------------------------------------------------------- HTTP: server-side request forgery


def test_loopback_first_hop_is_refused_by_default(web, tmp_path):
    web.routes["/api"] = [json_reply({"secret": 1})]
    web.routes["/a.png"] = [image_reply(PNG)]
    c = HttpClient(tmp_path / "cache", timeout=(1.0, 1.0), max_retries=0)
    with pytest.raises(HttpError, match="not a public address"):
        c.get_json(web.url("/api"))
    with pytest.raises(HttpError, match="not a public address"):
        c.get_image_bytes(web.url("/a.png"))
    # A loader built from default settings (as the web sources' records carry) too.
    with pytest.raises(HttpError, match="not a public address"):
        WebImageLoader(web.url("/a.png"))()
    assert web.hits["/api"] == 0 and web.hits["/a.png"] == 0


def test_loopback_by_name_is_refused_by_default(web, tmp_path):
    # "localhost" resolves (in /etc/hosts) to a loopback address: refused after resolving.
    web.routes["/api"] = [json_reply({"secret": 1})]
    c = HttpClient(None, timeout=(1.0, 1.0), max_retries=0)
    with pytest.raises(HttpError, match="not a public address"):
        c.get_json(f"http://localhost:{web.port}/api")
    assert web.hits["/api"] == 0


def test_allowing_loopback_is_explicit(web, tmp_path):
    web.routes["/api"] = [json_reply({"ok": True})]
    assert loopback_client(tmp_path).get_json(web.url("/api")) == {"ok": True}
    settings = ClientSettings(allowed_networks=["127.0.0.1", "::1/128"])
    assert settings.allowed_networks == ("127.0.0.1/32", "::1/128")
    for bad in ("127.0.0.1", ("localhost",), ("10.0.0.0/33",)):
        with pytest.raises(ValueError, match="allowed_networks"):
            ClientSettings(allowed_networks=bad)


def test_redirect_to_another_loopback_host_is_refused(web, tmp_path):
    # Only 127.0.0.1 is allowed: a redirect to a server on 127.0.0.2 is refused on that
    # hop, although the first hop was allowed.
    with FakeWeb("127.0.0.2") as inner:
        inner.routes["/secret.png"] = [image_reply(PNG)]
        web.routes["/r.png"] = [Reply(status=302, headers={"Location": inner.url("/secret.png")})]
        with pytest.raises(HttpError, match="not a public address") as info:
            loopback_client(tmp_path).get_image_bytes(web.url("/r.png"))
        assert info.value.url == inner.url("/secret.png")
        assert web.hits["/r.png"] == 1 and inner.hits["/secret.png"] == 0


@pytest.mark.parametrize(
    "target",
    [
        "http://169.254.169.254/x.png",  # The cloud metadata address (link-local).
        "http://10.1.2.3/x.png",
        "http://172.16.0.1/x.png",
        "http://192.168.1.1/x.png",
        "http://100.64.0.1/x.png",  # Carrier-grade NAT, shared address space.
        "http://0.0.0.0:{port}/x.png",  # Reaches this host on Linux.
        "http://127.0.0.2:{port}/x.png",
        "http://2130706434:{port}/x.png",  # 127.0.0.2 as one decimal number.
        "http://[::1]:{port}/x.png",
        "http://[fe80::1]/x.png",
        "http://[fd00::1]/x.png",
        "http://[::ffff:10.1.2.3]/x.png",  # IPv4-mapped private address.
    ],
)
def test_redirect_to_a_private_address_is_refused(web, tmp_path, target):
    target = target.format(port=web.port)
    web.routes["/r.png"] = [Reply(status=302, headers={"Location": target})]
    c = loopback_client(tmp_path, timeout=(3.0, 3.0))
    start = time.monotonic()
    with pytest.raises(HttpError, match="not a public address") as info:
        c.get_image_bytes(web.url("/r.png"))
    # Refused before connecting: no connect timeout was waited for.
    assert time.monotonic() - start < 1.0
    assert info.value.url == target and info.value.status is None
    assert web.hits["/r.png"] == 1  # The refusal is not retried.


# ---------------------------------------------------------------- HTTP: a total deadline


class DripServer:
    """A raw server on 127.0.0.1 that answers every connection with ``head``, then drips
    ``drip`` every ``interval`` seconds for up to ``seconds`` (never finishing)."""

    def __init__(self, head: bytes, drip: bytes, interval: float = 0.1, seconds: float = 20.0):
        self.head, self.drip, self.interval, self.seconds = head, drip, interval, seconds
        self.connections = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(8)
        self.port = self._sock.getsockname()[1]
        self._stop = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def _serve(self) -> None:
        self._sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except OSError:
                continue
            self.connections += 1
            threading.Thread(target=self._answer, args=(conn,), daemon=True).start()

    def _answer(self, conn: socket.socket) -> None:
        with conn:
            try:
                conn.recv(65536)
                conn.sendall(self.head)
                end = time.monotonic() + self.seconds
                while time.monotonic() < end and not self._stop.is_set():
                    conn.sendall(self.drip)
                    time.sleep(self.interval)
            except OSError:
                pass  # The client hung up: what the deadline should make it do.

    def close(self) -> None:
        self._stop.set()
        self._sock.close()


@pytest.fixture
def drip_headers():
    # A status line, then one header line every 0.1 s, forever: each read gets data well
    # within the read timeout, so only a total deadline stops it.
    server = DripServer(b"HTTP/1.1 200 OK\r\n", b"X-Drip: 1\r\n")
    yield server
    server.close()


@pytest.fixture
def drip_one_chunk():
    # Headers at once, then one chunk that declares 100000 bytes and gets one byte per 50 ms.
    head = b"HTTP/1.1 200 OK\r\nContent-Type: image/png\r\nTransfer-Encoding: chunked\r\n\r\n"
    server = DripServer(head + b"186a0\r\n", b"\0", interval=0.05)
    yield server
    server.close()


@pytest.mark.parametrize("kind", ["json", "image"])
def test_header_drip_is_stopped_by_max_time(drip_headers, tmp_path, kind):
    c = loopback_client(tmp_path, timeout=(1.0, 1.0), max_time=1.0, max_retries=2)
    fetch = c.get_json if kind == "json" else c.get_image_bytes
    result, elapsed = call_with_deadline(lambda: fetch(drip_headers.url("/drip")), 10.0)
    assert isinstance(result.get("error"), NetworkError), result
    assert "max_time" in str(result["error"])
    assert elapsed < 2.5
    assert drip_headers.connections == 1  # A deadline is not retried.


def test_byte_drip_inside_one_chunk_is_stopped_by_max_time(drip_one_chunk, tmp_path):
    c = loopback_client(tmp_path, timeout=(1.0, 1.0), max_time=1.0)
    result, elapsed = call_with_deadline(
        lambda: c.get_image_bytes(drip_one_chunk.url("/a.png")), 10.0
    )
    assert isinstance(result.get("error"), NetworkError), result
    assert "max_time" in str(result["error"])
    assert elapsed < 2.5


def test_max_time_spans_redirect_hops(tmp_path):
    # Each hop answers after 0.4 s, well within the read timeout; five hops take 2 s,
    # twice max_time.
    with FakeWeb() as web:
        for i in range(5):
            web.routes[f"/r{i}"] = [
                Reply(status=302, headers={"Location": f"/r{i + 1}"}, delay=0.4)
            ]
        web.routes["/r5"] = [image_reply(PNG)]
        c = loopback_client(tmp_path, timeout=(1.0, 1.0), max_time=1.0)
        start = time.monotonic()
        with pytest.raises(NetworkError, match="max_time"):
            c.get_image_bytes(web.url("/r0"))
        assert time.monotonic() - start < 1.6
        assert web.hits["/r5"] == 0


# ------------------------------------------------------------------------ folder source


class MeanEstimator:
    """A stand-in estimator: one person whose keypoints carry the image's mean grey."""

    name = "mean-test"
    version = "1"

    def estimate(self, image: np.ndarray) -> list[PoseDetection]:
        kp = np.tile(np.arange(14.0)[:, None], (1, 2)) + float(image.mean())
        return [PoseDetection(kp, np.ones(14), (image.shape[1], image.shape[0]))]

    def close(self) -> None:
        pass


def write_bmp(path: Path, grey: int, mtime_ns: int | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".bmp", np.full((48, 64, 3), grey, np.uint8))
    assert ok
    path.write_bytes(buf.tobytes())  # BMP: every 64x48 image has the same size.
    if mtime_ns is not None:
        os.utime(path, ns=(mtime_ns, mtime_ns))


def extract(folder: Path, db: PoseDatabase, query: str = ""):
    records = list(LocalFolderSource(folder).search(query, 100))
    summary = extract_poses(records, MeanEstimator, db, workers=0, progress=False, tag=query)
    poses = db.query(source="folder", record_ids=[r.id for r in records], estimator="mean-test")
    return summary, poses


def test_two_folders_with_equal_names_sizes_and_mtimes_share_no_poses(tmp_path):
    # Unpacked from two archives: same file names, sizes and mtimes, other pictures.
    stamp = 1_600_000_000_000_000_000
    for name in ("x.bmp", "y.bmp"):
        write_bmp(tmp_path / "a" / name, 40, stamp)
        write_bmp(tmp_path / "b" / name, 200, stamp)
    with PoseDatabase(tmp_path / "poses.sqlite") as db:
        first, poses_a = extract(tmp_path / "a", db)
        second, poses_b = extract(tmp_path / "b", db)
        assert (first.estimated, second.estimated, second.cached) == (2, 2, 0)
        np.testing.assert_allclose(poses_a.keypoints[:, 0, 0], 40.0)
        np.testing.assert_allclose(poses_b.keypoints[:, 0, 0], 200.0)
        # Back to the first folder: nothing is estimated twice, and its own poses return.
        again, poses_a2 = extract(tmp_path / "a", db)
        assert (again.estimated, again.cached) == (0, 2)
        np.testing.assert_allclose(poses_a2.keypoints[:, 0, 0], 40.0)
        # And a plain rerun of one folder is answered from the records alone.
        rerun, _ = extract(tmp_path / "a", db)
        assert (rerun.estimated, rerun.cached) == (0, 2)


def test_a_file_rewritten_in_place_with_its_old_mtime_is_estimated_again(tmp_path):
    stamp = 1_600_000_000_000_000_000
    write_bmp(tmp_path / "x.bmp", 40, stamp)
    with PoseDatabase(tmp_path / "poses.sqlite") as db:
        extract(tmp_path, db)
        time.sleep(0.01)  # The rewrite's change time differs from the first write's.
        write_bmp(tmp_path / "x.bmp", 200, stamp)  # Same inode, size and mtime.
        summary, poses = extract(tmp_path, db)
    assert summary.estimated == 1
    np.testing.assert_allclose(poses.keypoints[:, 0, 0], 200.0)


def test_a_query_matching_no_subfolder_says_so(tmp_path, caplog):
    write_bmp(tmp_path / "tree_pose" / "a.bmp", 10)
    write_bmp(tmp_path / "squat" / "b.bmp", 20)
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.sources.folder"):
        ids = [r.id for r in LocalFolderSource(tmp_path).search("warrior pose", 10)]
    assert ids == ["squat/b.bmp", "tree_pose/a.bmp"]  # Still every image, as documented...
    [message] = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    # ... but not silently: the warning names the query and the subfolders there are.
    assert "no subfolder matching 'warrior pose'" in message
    assert "squat, tree_pose" in message and "every image" in message
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.sources.folder"):
        list(LocalFolderSource(tmp_path).search("Tree-Pose", 10))
        list(LocalFolderSource(tmp_path / "squat").search("anything", 10))  # No subfolders.
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


@pytest.fixture
def odd_folder(tmp_path) -> Path:
    """A folder with one good image, a non-UTF-8 name, a FIFO, a device link and more."""
    folder = tmp_path / "odd"
    write_bmp(folder / "good.bmp", 90)
    raw = os.fsencode(folder)
    with open(raw + b"/caf\xe9-\xff.bmp", "wb") as fh:  # Latin-1 bytes: not UTF-8.
        fh.write((folder / "good.bmp").read_bytes())
    with open(raw + b"/empty-\xfe.bmp", "wb"):  # Unreadable too: its skip is stored.
        pass
    os.mkfifo(folder / "pipe.png")
    os.symlink("/dev/zero", folder / "zero.jpg")
    os.symlink(folder / "good.bmp", folder / "link.bmp")  # A link to a regular file: fine.
    os.symlink(folder / "nowhere.png", folder / "dangling.png")
    return folder


def test_odd_files_in_a_folder_neither_crash_nor_hang_a_run(odd_folder, tmp_path, caplog):
    def run():
        with PoseDatabase(tmp_path / "poses.sqlite") as db:
            return extract(odd_folder, db)

    with caplog.at_level(logging.WARNING):
        result, elapsed = call_with_deadline(run, 60.0)
    assert "error" not in result, result.get("error")
    summary, poses = result["value"]
    ids = sorted(r.id for r in LocalFolderSource(odd_folder).search("", 100))
    # The FIFO and the device are not images: left out of the search, with a warning.
    assert ids == ["caf\\xe9-\\xff.bmp", "dangling.png", "empty-\\xfe.bmp", "good.bmp", "link.bmp"]
    for rid in ids:
        rid.encode("utf-8")  # Bytes-safe keys: every id is valid UTF-8.
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "pipe.png" in warned and "zero.jpg" in warned and "not a regular file" in warned
    # Three readable copies of one picture, two skips (dangling link, empty file).
    assert (summary.total, summary.with_person, summary.skipped) == (5, 3, 2)
    np.testing.assert_allclose(poses.keypoints[:, 0, 0], 90.0)


@pytest.mark.parametrize("name", ["pipe.png", "zero.jpg"])
def test_loader_refuses_a_fifo_or_device_without_reading(odd_folder, name):
    # Straight to the loader (as if the file was swapped in after the search).
    result, elapsed = call_with_deadline(FileLoader(str(odd_folder / name)), 10.0)
    assert isinstance(result.get("error"), UnreadableImageError), result
    assert "not a regular file" in str(result["error"])
    assert elapsed < 2.0


def test_loader_error_of_a_non_utf8_name_is_storable(odd_folder):
    [path] = [p for p in os.listdir(os.fsencode(odd_folder)) if p.startswith(b"empty-")]
    with pytest.raises(UnreadableImageError) as info:
        FileLoader(os.fsdecode(os.fsencode(odd_folder) + b"/" + path))()
    str(info.value).encode("utf-8")  # What the pose database stores as the skip reason.
    assert "empty-\\xfe.bmp" in str(info.value)


# --------------------------------------------------------------------------- COCO reader

_PERSON = [float(v) for i in range(17) for v in (10.0 + 3 * i, 20.0 + 5 * i, 2)]


def coco_dataset(n_images: int = 3) -> dict:
    """A valid COCO keypoint file: image i (640x480) with one full person, annotation 100+i."""
    return {
        "licenses": [{"id": 1, "name": "CC BY 2.0", "url": "https://creativecommons.org/"}],
        "categories": [{"id": 1, "name": "person", "keypoints": list(COCO_KEYPOINTS)}],
        "images": [
            {"id": i, "file_name": f"{i}.jpg", "width": 640, "height": 480, "license": 1}
            for i in range(n_images)
        ],
        "annotations": [
            {"id": 100 + i, "image_id": i, "category_id": 1, "keypoints": list(_PERSON)}
            for i in range(n_images)
        ],
    }


def coco_records(path: Path, data) -> list:
    path.write_text(json.dumps(data))  # Python's json writes NaN and Infinity as JSON does.
    return list(CocoKeypointSource(path).search("", 100))


@pytest.mark.parametrize(
    "field, value",
    [
        ("keypoints", ["10", "20", "2"] * 17),  # Strings instead of numbers.
        ("keypoints", "10,20,2"),
        ("keypoints", {"nose": [1, 2, 2]}),
        ("keypoints", None),
        ("keypoints", [[1, 2, 2]] * 17),
        ("keypoints", _PERSON[:-1] + [float("nan")]),
        ("score", "high"),
        ("score", float("nan")),
        ("score", [0.5]),
        ("score", -1e309),
        ("image_id", [1, 2]),  # Unhashable.
        ("image_id", {"id": 1}),
    ],
)
def test_a_malformed_annotation_is_skipped_with_a_warning(tmp_path, caplog, field, value):
    data = coco_dataset()
    data["annotations"][1][field] = value
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.sources.coco"):
        records = coco_records(tmp_path / "k.json", data)
    people = {r.id: len(r.metadata["detections"]) for r in records}
    # The others keep their person; the bad one is gone, and a warning names it.
    assert people["k/0"] == 1 and people["k/2"] == 1 and people.get("k/1", 0) == 0
    assert "annotation 101" in caplog.text


@pytest.mark.parametrize(
    "field, value",
    [
        ("width", 10**30),
        ("width", float("inf")),
        ("width", float("nan")),
        ("width", -640),
        ("width", 640.5),
        ("width", True),
        ("width", "wide"),
        ("width", [640]),
        ("height", None),
        ("id", [1]),  # Unhashable id.
    ],
)
def test_an_image_with_a_malformed_entry_is_skipped_with_a_warning(tmp_path, caplog, field, value):
    data = coco_dataset()
    data["images"][1][field] = value
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.sources.coco"):
        records = coco_records(tmp_path / "k.json", data)
    assert [r.id for r in records] == ["k/0", "k/2"]
    assert "skipped image" in caplog.text


def test_entries_that_are_not_objects_are_skipped(tmp_path, caplog):
    data = coco_dataset()
    data["images"].insert(1, "1.jpg")
    data["annotations"][1:1] = [None, 7, ["x"]]
    data["licenses"].append("CC0")
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.sources.coco"):
        records = coco_records(tmp_path / "k.json", data)
    assert [r.id for r in records] == ["k/0", "k/1", "k/2"]
    assert all(len(r.metadata["detections"]) == 1 for r in records)
    assert "not an object" in caplog.text


@pytest.mark.parametrize(
    "key, value",
    [
        ("images", {"0": {"id": 0}}),
        ("images", "0.jpg"),
        ("images", None),
        ("annotations", {"id": 1}),
        ("annotations", 3),
        ("categories", {"keypoints": []}),
        ("categories", ["person"]),
        ("categories", [{"name": "person", "keypoints": 17}]),
        ("licenses", 4),
        ("licenses", {"id": 1}),
    ],
)
def test_wrong_top_level_shapes_are_a_source_error(tmp_path, key, value):
    data = coco_dataset()
    data[key] = value
    with pytest.raises(SourceError, match=key):
        coco_records(tmp_path / "k.json", data)


@pytest.mark.parametrize(
    "where, url",
    [
        ("coco_url", "javascript:alert(document.cookie)"),
        ("flickr_url", " JavaScript:alert(1)"),
        ("coco_url", "data:text/html,<script>alert(1)</script>"),
        ("licence", "javascript:alert(1)"),
        ("coco_url", "file:///etc/passwd"),
    ],
)
def test_only_http_urls_reach_a_record(tmp_path, where, url):
    # A record's url becomes a link in the report: javascript: and friends never get there.
    data = coco_dataset(1)
    if where == "licence":
        data["licenses"][0]["url"] = url
    else:
        data["images"][0][where] = url
    [record] = coco_records(tmp_path / "k.json", data)
    assert record.url is None or record.url.split(":", 1)[0] in ("http", "https")
    assert record.url != url and url.strip() not in record.attribution


def test_http_urls_still_reach_a_record(tmp_path):
    data = coco_dataset(1)
    data["images"][0]["coco_url"] = "javascript:alert(1)"
    data["images"][0]["flickr_url"] = "http://farm1.example.org/a.jpg"
    [record] = coco_records(tmp_path / "k.json", data)
    assert record.url == "http://farm1.example.org/a.jpg"


def test_malformed_annotations_reach_the_pose_database_as_skips_not_a_crash(tmp_path):
    data = coco_dataset()
    data["annotations"][0]["score"] = "0.9"
    data["images"][2]["width"] = float("inf")
    records = coco_records(tmp_path / "k.json", data)
    with PoseDatabase(tmp_path / "p.sqlite") as db:
        summary = extract_poses(records, MeanEstimator, db, workers=0, progress=False)
    assert (summary.total, summary.with_person, summary.no_person) == (2, 1, 1)


# Property tests: any JSON value anywhere gives records or a SourceError, nothing else.

_JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**40), max_value=10**40)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)
_ANNOTATION_FIELDS = ["keypoints", "score", "image_id", "iscrowd", "num_keypoints", "id"]
_IMAGE_FIELDS = ["id", "width", "height", "file_name", "license", "coco_url", "flickr_url"]
_TOP_LEVEL = ["images", "annotations", "categories", "licenses"]
# Derandomized (the same examples every run, as the suite's seeded tests) and without an
# example database (nothing written into the tree).
_FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def check_records(records) -> None:
    for r in records:
        width, height = r.metadata["image_size"]
        assert isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0
        for det in r.metadata["detections"]:
            assert isinstance(det, PoseDetection) and det.image_size == (width, height)
            assert math.isfinite(det.score) and 0.0 <= det.score <= 1.0
        assert r.url is None or r.url.split(":", 1)[0] in ("http", "https")
        json.dumps(r.provenance())  # What pose.json writes.


@_FUZZ
@given(field=st.sampled_from(_ANNOTATION_FIELDS), value=_JSON)
def test_any_annotation_field_value_is_read_or_skipped(tmp_path, field, value):
    data = coco_dataset()
    data["annotations"][1][field] = value
    records = coco_records(tmp_path / "k.json", data)
    check_records(records)
    people = {r.id: len(r.metadata["detections"]) for r in records}
    assert people["k/0"] == 1 and people["k/2"] == 1  # The good ones are never lost.


@_FUZZ
@given(field=st.sampled_from(_IMAGE_FIELDS), value=_JSON)
def test_any_image_field_value_is_read_or_skipped(tmp_path, field, value):
    data = coco_dataset()
    data["images"][1][field] = value
    records = coco_records(tmp_path / "k.json", data)
    check_records(records)
    assert {"k/0", "k/2"} <= {r.id for r in records}


@_FUZZ
@given(key=st.sampled_from(_TOP_LEVEL), value=_JSON)
def test_any_top_level_value_gives_records_or_a_source_error(tmp_path, key, value):
    data = coco_dataset()
    data[key] = value
    try:
        records = coco_records(tmp_path / "k.json", data)
    except SourceError:
        return
    check_records(records)


@_FUZZ
@given(entry=_JSON, at=st.integers(0, 3), where=st.sampled_from(["images", "annotations"]))
def test_any_list_entry_is_read_or_skipped(tmp_path, entry, at, where):
    data = coco_dataset()
    data[where].insert(at, entry)
    records = coco_records(tmp_path / "k.json", data)
    check_records(records)
    assert {"k/0", "k/1", "k/2"} <= {r.id for r in records}


# ------------------------------------------------------------------------ pose database


def result(i: int, status: str = "ok") -> StoredResult:
    det = PoseDetection(np.tile(np.arange(14.0)[:, None], (1, 2)) + i, np.ones(14), (64, 48))
    return StoredResult(f"hash{i}", "mean-test", "1", status, (64, 48), (det,) * (status == "ok"))


def test_a_locked_database_fails_honestly_when_this_process_wrote_nothing(tmp_path):
    path = tmp_path / "poses.sqlite"
    holder = PoseDatabase(path)
    holder.add_result(result(0))  # Another run mid-batch: its write transaction is open.
    db = PoseDatabase(path, timeout=0.1, retries=2)
    start = time.monotonic()
    with pytest.raises(PoseDatabaseError, match="locked") as info:
        db.add_result(result(1))
    message = str(info.value)
    assert str(path) in message and "3 tries" in message
    assert "stored nothing" in message and "kept" not in message
    assert time.monotonic() - start >= 0.3  # It did wait, three times.
    holder.close()
    db.close()


def test_a_locked_database_says_what_this_process_stored_before(tmp_path):
    path = tmp_path / "poses.sqlite"
    db = PoseDatabase(path, timeout=0.1, retries=1)
    for i in range(3):
        db.add_result(result(i))
    db.commit()
    holder = PoseDatabase(path)
    holder.add_result(result(9))
    with pytest.raises(PoseDatabaseError, match="locked") as info:
        db.add_result(result(3))
    assert "The 3 results this process stored before are kept" in str(info.value)
    holder.close()
    db.close()


def test_a_lock_released_while_retrying_is_waited_for(tmp_path):
    path = tmp_path / "poses.sqlite"
    PoseDatabase(path).close()
    locked = threading.Event()

    def other_run() -> None:  # Holds the lock for 0.4 s, then commits its batch.
        with PoseDatabase(path) as holder:
            holder.add_result(result(0))
            locked.set()
            time.sleep(0.4)

    thread = threading.Thread(target=other_run)
    thread.start()
    locked.wait(5)
    db = PoseDatabase(path, timeout=0.15, retries=6)
    db.add_result(result(1))  # One busy timeout (0.15 s) alone would have failed.
    db.commit()
    thread.join()
    assert len(db) == 2
    db.close()


def test_an_extraction_into_a_locked_database_is_a_pose_database_error(tmp_path):
    write_bmp(tmp_path / "imgs" / "a.bmp", 10)
    path = tmp_path / "poses.sqlite"
    holder = PoseDatabase(path)
    holder.add_result(result(0))
    with PoseDatabase(path, timeout=0.1, retries=1) as db, pytest.raises(PoseDatabaseError):
        extract_poses(
            LocalFolderSource(tmp_path / "imgs").search("", 5),
            MeanEstimator,
            db,
            workers=0,
            progress=False,
        )
    holder.close()


def corrupt(path: Path) -> None:
    """Overwrite every page but the first (the schema) with noise."""
    data = bytearray(path.read_bytes())
    page = int.from_bytes(data[16:18], "big") or 65536
    noise = np.random.default_rng(0).integers(0, 256, len(data) - page, dtype=np.uint8)
    data[page:] = noise.tobytes()
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["pages", "header"])
def test_a_corrupt_database_says_to_delete_it(tmp_path, damage):
    path = tmp_path / "poses.sqlite"
    with PoseDatabase(path) as db:
        for i in range(300):
            db.add_result(result(i))
    if damage == "pages":
        corrupt(path)
    else:
        path.write_bytes(b"not a database at all" * 100)
    with pytest.raises(PoseDatabaseError) as info:
        with PoseDatabase(path) as db:
            db.query(estimator="mean-test")
            db.get("hash5", "mean-test", "1")
    message = str(info.value)
    assert str(path) in message and "delete" in message and "rebuil" in message


def test_text_that_is_not_utf8_is_stored_and_found_again(tmp_path):
    # A JSON file can carry lone surrogates ("\udcff"): ids and statuses must still store.
    odd = "k/\udcff\ud800"
    with PoseDatabase(tmp_path / "poses.sqlite") as db:
        db.add_result(result(1, status=f"skipped: unreadable image: {odd}: empty file."))
        db.add_result(result(2))
        for i in (1, 2):
            prov = {"id": f"{odd}{i}", "source": "coco", "url": None, "licence": odd}
            db.add_record(prov, f"hash{i}", tag=odd, fingerprint=odd)
        db.commit()
        assert db.record_status("coco", f"{odd}2", "mean-test", "1", odd) == ("hash2", "ok")
        assert db.record_status("coco", f"{odd}1", "mean-test", "1")[1].startswith("skipped")
        poses = db.query(source="coco", record_ids=[f"{odd}2"], tag=odd)
        assert list(poses.content_hashes) == ["hash2"]
        assert poses.record_ids[0].encode("utf-8")  # Stored as valid UTF-8 text.


# ------------------------------------------------------------------ lifting corpus cache


def test_corpus_cache_follows_the_runs_cache_dir(tmp_path, monkeypatch):
    from humanoid_pose.lifting import corpus

    monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path / "env"))
    with corpus.use_cache_dir(tmp_path / "run") as where:
        assert where == tmp_path / "run" and corpus.cache_dir() == where
        corpus.sample_configurations(n=3, seed=1234)
    assert len(list((tmp_path / "run").glob("corpus_*.npz"))) == 1
    assert not (tmp_path / "env").exists()
    assert corpus.cache_dir() == tmp_path / "env"  # Restored after the run.
    monkeypatch.delenv("HUMANOID_POSE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert corpus.cache_dir() == tmp_path / "xdg" / "humanoid-pose"  # The pose database's rule.


def test_an_unwritable_corpus_cache_is_a_warning_not_a_failure(tmp_path, monkeypatch, caplog):
    from humanoid_pose.lifting import corpus

    (tmp_path / "home").write_text("a file where the cache folder should be")
    monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path / "home" / "cache"))
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.lifting.corpus"):
        qpos, poses = corpus.sample_configurations(n=3, seed=4321)
    assert poses.shape == (3, 14, 3) and len(qpos) == 3
    assert "Cannot write the corpus cache" in caplog.text


# --------------------------------------------------------------------------- models
_SITES = "".join(
    f'<site name="{n}" pos="0 {0.01 * i} {0.1 * i}"/>'
    for i, n in enumerate(
        ["head", "neck", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
         "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee",
         "left_ankle", "right_ankle"]
    )
)  # fmt: skip


def test_an_mjcf_without_hinge_joints_is_refused_at_load(tmp_path):
    # Every keypoint site present, a free root, but nothing to pose: before, it loaded
    # (0 joints) and failed later inside the IK or the physics.
    from humanoid_pose.errors import InvalidModelError
    from humanoid_pose.robot.model import load_humanoid

    path = tmp_path / "brick.xml"
    path.write_text(
        '<mujoco><worldbody><body name="torso" pos="0 0 1"><freejoint/>'
        f'<geom type="box" size="0.1 0.1 0.3"/>{_SITES}</body></worldbody></mujoco>'
    )
    with pytest.raises(InvalidModelError, match="no hinge joint"):
        load_humanoid(path)


def test_a_file_named_like_a_built_in_model_is_loaded_as_that_file(tmp_path):
    # models/humanoid.xml's name on another file: the file is read (and here refused
    # for its missing sites), never swapped for the built-in humanoid.
    from humanoid_pose.errors import InvalidModelError
    from humanoid_pose.robot.model import load_humanoid

    for stem in ("humanoid", "cmu", "dm_suite", "g1"):
        path = tmp_path / stem / f"{stem}.xml"
        path.parent.mkdir()
        path.write_text(
            '<mujoco><worldbody><body name="lone" pos="0 0 1"><freejoint/>'
            '<geom type="sphere" size="0.1"/></body></worldbody></mujoco>'
        )
        with pytest.raises(InvalidModelError, match="has no sites"):
            load_humanoid(path)
        with pytest.raises(InvalidModelError, match="has no sites"):
            load_humanoid(str(path))


# --------------------------------------------------------------------------- huge runs
def test_a_million_images_is_refused_before_any_record_is_built(tmp_path):
    # Before: --images 1000000 built every record (about 8 KiB each) before the first
    # estimate. Now a usage error (exit 2) in well under a second, nothing searched.
    import subprocess
    import sys

    from humanoid_pose.pipeline import MAX_IMAGES, learn_pose

    start = time.perf_counter()
    with pytest.raises(ValueError, match=f"between 1 and {MAX_IMAGES}"):
        learn_pose("tree pose", n_images=1_000_000, cache_dir=tmp_path / "cache")
    assert time.perf_counter() - start < 5.0
    assert not (tmp_path / "cache").exists()
    proc = subprocess.run(
        [sys.executable, "-m", "humanoid_pose.cli", "learn", "tree pose", "--out",
         str(tmp_path / "run"), "--images", "1000000", "--cache-dir", str(tmp_path / "cache")],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 2 and "--images must be between 1 and" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "cache").exists()


def test_a_coco_file_name_cannot_lead_out_of_its_folder(tmp_path, caplog):
    # An annotation file that names "../secret.png", an absolute path or a link out of
    # its folder: before, the loader read the file wherever it was.
    secret = tmp_path / "secret.png"
    cv2.imwrite(str(secret), np.full((48, 32, 3), 200, np.uint8))
    folder = tmp_path / "set"
    folder.mkdir()
    (folder / "link.png").symlink_to(secret)
    cv2.imwrite(str(folder / "inside.png"), np.full((48, 32, 3), 100, np.uint8))
    data = coco_dataset(4)
    names = ["../secret.png", str(secret), "link.png", "inside.png"]
    for image, name in zip(data["images"], names):
        image["file_name"] = name
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.sources.coco"):
        records = coco_records(folder / "ann.json", data)
    assert len(records) == 4
    for record in records[:3]:
        with pytest.raises(UnreadableImageError):
            record.loader()
    assert caplog.text.count("leads out of the images folder") == 3
    assert records[3].loader().shape[:2] == (48, 32)  # A file inside is read as before.
