"""Odd ids and paths on every route that takes one: dot segments (plain and percent-encoded), encoded
slashes, NUL bytes, 10 kB ids, unicode, bytes that are not UTF-8. Each answer is the exact 404 (or the
422 of a path parameter that must be an integer), never a 500, and never a byte of a file outside the
map's directory: canary files sit beside the map, in another map and above the data directory. Through
the ASGI app (percent-encoded forms) and over sockets through ``navtiles serve``'s raw tile protocol
(literal ``..`` too, which HTTP clients normalise away before sending).
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterator
from urllib.parse import unquote

import pytest

from tests.test_auth_matrix import CASES, Case, World, app_routes, build_world
from tests.test_tile_protocol import _exchange, _request

CANARY = f"CANARY-{uuid.uuid4().hex}"
INT_PARAMS = {"cell_id", "from_id", "to_id"}

#: (name, the value as sent in the URL, expected status for a string id, for an integer id)
ODD = [
    ("dots", "%2e%2e", 404, 422),
    ("DOTS", "%2E%2E", 404, 422),
    ("dots-up", "..%2F..%2F..%2Fcanary.json", 404, 404),
    ("dots-up-backslash", "..%5C..%5Ccanary.json", 404, 422),
    ("encoded-slash", "%2F", 404, 404),
    ("nul", "%00", 404, 422),
    ("nul-suffix", "1%00", 404, 422),
    ("long", "9" * 10_000, 404, 422),
    ("long-letters", "é" * 5_000, 404, 422),
    ("unicode", "%C3%A9%E6%BC%A2%F0%9F%9A%81", 404, 422),
    ("not-utf8", "%ff%fe", 404, 422),
    ("negative", "-1", 404, 404),
    ("huge", "99999999999999999999", 404, 404),
]


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Iterator[World]:
    yield from build_world(tmp_path_factory)


def _param_cases() -> list[tuple[Case, str]]:
    return [(c, p) for c in CASES for p in re.findall(r"\{(\w+)(?::\w+)?\}", c.route)]


def _plant_canaries(w) -> None:
    (w.settings.data_dir / "canary.json").write_text(CANARY)
    (w.settings.data_dir.parent / "canary.json").write_text(CANARY)
    (w.settings.maps_dir / "canary.json").write_text(CANARY)
    (w.settings.maps_dir / w.map_id / "canary.json").write_text(CANARY)  # in the map, not in its tiles
    other = w.settings.maps_dir / "map_0000000000000000" / "tiles"
    other.mkdir(parents=True, exist_ok=True)
    (other / "tileset.json").write_text(CANARY)


def _with(case: Case, url: str, param: str, value: str) -> str:
    """``url`` (a case's request of ``case.route``) with path parameter ``param`` set to ``value``."""
    names = re.findall(r"\{(\w+)(?::\w+)?\}", case.route)
    pattern = re.escape(case.route)
    for n in names:
        pattern = re.sub(r"\\\{" + n + r"(?::path)?\\\}", f"(?P<{n}>.+)" if n == "rel" else f"(?P<{n}>[^/]+)", pattern)
    path, sep, query = url.partition("?")
    m = re.fullmatch(pattern, path)
    assert m is not None, (case.route, url)
    return path[:m.start(param)] + value + path[m.end(param):] + sep + query


def _expected(param: str, str_status: int, int_status: int) -> int:
    return int_status if param in INT_PARAMS else str_status


def test_every_route_with_an_id_or_a_path_is_covered(world):
    with_params = {(m, p) for m, p in app_routes(world.client.app) if "{" in p}
    assert with_params == {(c.method, c.route) for c, _ in _param_cases()}
    assert len({(c.method, c.route, p) for c, p in _param_cases()}) >= 25


@pytest.mark.parametrize(("case", "param"), _param_cases(), ids=lambda x: x.id if isinstance(x, Case) else x)
def test_odd_ids_through_the_app(world, case: Case, param: str):
    w = world
    _plant_canaries(w)
    target, kwargs = case.request(w, "admin")
    failures = []
    for name, value, str_status, int_status in ODD:
        odd = _with(case, target, param, value)
        r = w.client.request(case.method, odd, headers=w.keys["admin"], **kwargs)
        want, allow = _expected(param, str_status, int_status), None
        if "%2F" in value and case.method not in ("GET", "HEAD"):
            want = 405  # a path no route takes falls to the viewer's static files, which answer only GET
        elif "%2F" in value and case.method == "HEAD" and re.fullmatch(r"/tiles/[^/]+/.+", unquote(odd)):
            want, allow = 405, "GET"  # decoded, the path is GET /tiles/{map_id}/{rel:path}'s, which takes only GET
        if r.status_code != want or CANARY.encode() in r.content or (allow and r.headers.get("allow") != allow):
            failures.append((name, r.status_code, want, r.content[:200]))
            continue
        if case.method == "HEAD":
            continue
        body = r.json()
        if "%2F" in value:  # a decoded slash: the path may name no route (the framework's plain 404)
            assert set(body) == {"error"} or body == {"detail": "Not Found"}, (name, body)
            continue
        assert set(body) == {"error"}, (name, body)  # the route's own answer about this value
        if r.status_code == 422:
            assert body["error"]["code"] == "validation_error"
            assert [d["field"] for d in body["error"]["details"]] == [f"path.{param}"], (name, body)
        else:
            assert body["error"]["code"].endswith("not_found"), (name, body)
    assert failures == []


#: literal dot segments and raw bytes, as only a raw request line can carry them
RAW = [
    ("/tiles/{m}/../../canary.json", 404),
    ("/tiles/{m}/../../../canary.json", 404),
    ("/tiles/{m}/../map_0000000000000000/tileset.json", 404),
    ("/tiles/{m}/cells/../../canary.json", 404),
    ("/tiles/{m}/cells/../../../../../../../../etc/passwd", 404),
    ("/tiles/../../../canary.json", 404),
    ("/tiles/{m}/..%2F..%2Fcanary.json", 404),
    ("/tiles/{m}/%2e%2e/%2e%2e/canary.json", 404),
    ("/tiles/{m}/%2e%2e/map_0000000000000000/tileset.json", 404),
    ("/tiles/{m}/tileset.json%00", 404),
    ("/tiles/{m}/tileset.json%00.glb", 404),
    ("/tiles/{m}/cells/%2e%2e.glb", 422),
    ("/tiles/{m}/cells/0/to/%2e%2e.glb", 422),
    ("/tiles/{m}/cells/0/upgrade/..%2F1.glb", 404),
    ("/tiles/%2e%2e/cells/0.glb", 404),
    ("/tiles/{m}/" + "a" * 10_000 + ".json", 404),
    ("/tiles/{m}/" + "a/" * 2_000 + "x.json", 404),
    ("/tiles/{m}/é漢字.json", 400),  # raw UTF-8 in the request line: the HTTP parser refuses it
    ("/api/maps/../../canary.json", 404),
    ("/api/maps/{m}/../../canary.json", 404),
    ("/api/clips/../canary.json/audio", 404),
    ("/api/jobs/..", 404),
    ("/../canary.json", 404),
    ("/%2e%2e/canary.json", 404),
    ("/..%2Fcanary.json", 404),
    ("/index.html/../../canary.json", 404),
]


def _raw_get(w, path: str) -> bytes:
    head = _request("GET", "PATH", {"Authorization": w.keys["admin"]["Authorization"]})
    return _exchange(w.raw, [("GET", head.replace(b"PATH", path.encode()))])[0]


@pytest.mark.parametrize(("path", "status"), RAW, ids=[p[:60] for p, _ in RAW])
def test_dot_segments_and_odd_bytes_over_the_raw_protocol(world, path: str, status: int):
    w = world
    _plant_canaries(w)
    answer = _raw_get(w, path.replace("{m}", w.map_id))
    assert int(answer[9:12]) == status, answer[:300]
    assert CANARY.encode() not in answer


def test_bytes_no_http_server_takes(world):
    """A NUL byte or a space in the request line is refused by the HTTP parser itself: 400."""
    w = world
    for path in (b"/tiles/%s/tileset.json\x00" % w.map_id.encode(), b"/tiles/%s/tile set.json" % w.map_id.encode()):
        head = _request("GET", "PATH", {"Authorization": w.keys["admin"]["Authorization"]}).replace(b"PATH", path)
        answer = _exchange(w.raw, [("GET", head)])[0]
        assert answer == b"" or int(answer[9:12]) == 400, answer[:200]
        assert CANARY.encode() not in answer
