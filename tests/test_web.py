"""The web-source base class (sources/web.py): what Openverse and Wikimedia share."""

from __future__ import annotations

import pytest

from humanoid_pose.errors import InvalidQueryError
from humanoid_pose.images.sources.base import ImageSource
from humanoid_pose.images.sources.http import HttpClient
from humanoid_pose.images.sources.openverse import OpenverseSource
from humanoid_pose.images.sources.web import WebSource
from humanoid_pose.images.sources.wikimedia import WikimediaSource

SOURCES = [
    (OpenverseSource, "base_url", "http://127.0.0.1:1/v1/"),
    (WikimediaSource, "api_url", "http://127.0.0.1:1/w/api.php"),
]


def test_base_class_is_abstract():
    with pytest.raises(TypeError):
        WebSource(None, cache_dir=None, dedupe_content=True, download_workers=1)


@pytest.mark.parametrize(("cls", "field", "url"), SOURCES)
def test_repr_names_the_endpoint_and_client(cls, field, url):
    source = cls(HttpClient(None), **{field: url})
    assert repr(source) == f"{cls.__name__}({field}={url!r}, client=HttpClient(cache_dir=None))"


@pytest.mark.parametrize(("cls", "field", "url"), SOURCES)
def test_shared_constructor(cls, field, url, tmp_path):
    source = cls(cache_dir=tmp_path, dedupe_content=False, download_workers=3, **{field: url})
    assert isinstance(source, WebSource) and isinstance(source, ImageSource)
    assert source.client.cache_dir == tmp_path
    assert (source.dedupe_content, source.download_workers) == (False, 3)
    client = HttpClient(None)
    assert cls(client).client is client
    with pytest.raises(ValueError, match="either client or cache_dir"):
        cls(client, cache_dir=tmp_path)
    for bad in (0, -1, 1.5, "2"):
        with pytest.raises(ValueError, match="download_workers"):
            cls(download_workers=bad)


@pytest.mark.parametrize(("cls", "field", "url"), SOURCES)
def test_default_workers_differ(cls, field, url):
    expected = {OpenverseSource: 4, WikimediaSource: 1}[cls]
    assert cls(HttpClient(None)).download_workers == expected


@pytest.mark.parametrize(("cls", "field", "url"), SOURCES)
def test_search_checks_the_query_first(cls, field, url):
    source = cls(HttpClient(None), **{field: url})
    with pytest.raises(InvalidQueryError):
        source.search(" ", 3)
