"""Per-key token buckets on the ingest and upload routes: the bucket itself on a clock the test
advances by hand, then each route over HTTP with small limits (429, ``Retry-After`` in whole seconds,
the house error body, nothing stored), other keys and other roles untouched, and the 429 in the
OpenAPI of exactly those routes."""

from __future__ import annotations

import math
from datetime import UTC, datetime

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Database
from server.ratelimit import GROUPS, RATE_LIMITED, TokenBuckets
from server.settings import Settings
from tests.conftest import BOOTSTRAP, leftovers, make_key
from tests.test_auth_matrix import _cloud, _wav

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_a_bucket_gives_its_burst_then_refills_at_its_rate():
    clock = Clock()
    b = TokenBuckets(rate_per_s=0.5, burst=3, clock=clock)
    assert [b.take("k") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert b.take("k") == pytest.approx(2.0)  # one token takes 1 / 0.5 s
    assert b.take("other") == 0.0  # per key
    clock.t += 1.0
    assert b.take("k") == pytest.approx(1.0)  # half a token back; a refused request takes none
    clock.t += 1.0
    assert b.take("k") == 0.0 and b.take("k") == pytest.approx(2.0)
    clock.t += 3600.0  # refills to the burst, not beyond
    assert [b.take("k") for _ in range(4)][-1] == pytest.approx(2.0)
    assert TokenBuckets(rate_per_s=0, burst=1, clock=clock).take("k") == 0.0  # 0: no limit


def test_refilled_buckets_are_forgotten_without_changing_answers(monkeypatch):
    import server.ratelimit as rl

    monkeypatch.setattr(rl, "_MAX_BUCKETS", 100)
    clock = Clock()
    b = TokenBuckets(rate_per_s=1.0, burst=2, clock=clock)
    for i in range(100):
        b.take(f"k{i}")
    clock.t += 5.0  # every bucket is full again
    assert b.take("busy") == 0.0 and b.take("busy") == 0.0  # the 101st bucket: the full ones go
    assert set(b._buckets) == {"busy"}
    for i in range(100):
        assert b.take(f"new{i}") == 0.0
    assert "busy" in b._buckets and len(b._buckets) == 1 + 100  # short of their burst: all kept
    assert b.take("busy") > 0  # so its key is still limited


def _limited(tmp_path, group: str, rate: float, burst: int) -> Settings:
    limits = {f"rate_{g}_per_s": 0.0 for g in GROUPS} | {f"rate_{group}_per_s": rate, f"rate_{group}_burst": burst}
    return Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0, audio_workers=0, **limits)


def _assert_429(r, retry_after: int) -> None:
    assert r.status_code == 429, r.text
    assert r.headers["retry-after"] == str(retry_after)
    body = r.json()
    assert set(body) == {"error"} and body["error"]["code"] == "rate_limited"
    assert body["error"]["details"]["retry_after_s"] == retry_after and f"in {retry_after} s" in body["error"]["message"]


def _report(rid: str, sid: str) -> dict:
    now = datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return {"reports": [{"id": rid, "sensor_id": sid, "time": now, "type": "acoustic_event", "label": "siren"}]}


def _events(settings: Settings) -> int:
    with Database(settings.db_path).connect() as conn:
        return conn.execute("SELECT count(*) FROM events").fetchone()[0]


def test_reports_are_limited_per_key(tmp_path):
    settings = _limited(tmp_path, "reports", rate=0.05, burst=3)
    with TestClient(create_app(settings)) as c:
        for sid in ("s1", "s2"):
            assert c.post("/api/sensors", headers=ADMIN, json={"id": sid, "kind": "acoustic",
                                                               "position": {"x": 0, "y": 0, "z": 0}}).status_code == 201
        one, two = make_key(settings, "ingest", ["s1"]), make_key(settings, "ingest", ["s2"])
        operator = make_key(settings, "operator")
        for i in range(3):
            assert c.post("/api/reports", headers=one, json=_report(f"a{i}", "s1")).status_code == 200
        stored = _events(settings)
        _assert_429(c.post("/api/reports", headers=one, json=_report("a3", "s1")), math.ceil(1 / 0.05))
        assert _events(settings) == stored  # refused: nothing stored
        # another key has its own bucket; a key with no right to the route is 403, never 429; no key 401
        assert [c.post("/api/reports", headers=two, json=_report(f"b{i}", "s2")).status_code for i in range(4)] \
            == [200, 200, 200, 429]
        assert {c.post("/api/reports", headers=operator, json=_report("o", "s1")).status_code for _ in range(5)} == {403}
        assert c.post("/api/reports", json=_report("n", "s1")).status_code == 401
        # the bootstrap admin key is limited like any other key, in a bucket of its own
        assert [c.post("/api/reports", headers=ADMIN, json=_report(f"c{i}", "s1")).status_code for i in range(4)] \
            == [200, 200, 200, 429]
        # the other routes are not in this group
        assert c.get("/api/events", headers=ADMIN).status_code == 200


def test_audio_is_limited_per_key(tmp_path):
    settings = _limited(tmp_path, "audio", rate=0.01, burst=1)
    wav = _wav(0.2)
    with TestClient(create_app(settings)) as c:
        assert c.post("/api/sensors", headers=ADMIN, json={"id": "mic", "kind": "acoustic",
                                                           "position": {"x": 0, "y": 0, "z": 0}}).status_code == 201
        key = make_key(settings, "ingest", ["mic"])
        assert c.post("/api/sensors/mic/audio", headers=key, files={"file": ("a.wav", wav)}).status_code == 202
        clips = sorted((settings.data_dir / "clips").iterdir())
        _assert_429(c.post("/api/sensors/mic/audio", headers=key, files={"file": ("b.wav", wav)}), 100)
        assert sorted((settings.data_dir / "clips").iterdir()) == clips
        assert c.post("/api/sensors/mic/audio", headers=ADMIN, files={"file": ("c.wav", wav)}).status_code == 202


def test_uploads_are_limited_per_key_before_the_body_is_stored(tmp_path):
    settings = _limited(tmp_path, "uploads", rate=1 / 30, burst=1)
    cloud = _cloud(tmp_path / "c.npy", 300)
    with TestClient(create_app(settings)) as c:
        assert c.post("/api/maps", headers=ADMIN, files={"file": (cloud.name, cloud.read_bytes())}).status_code == 202
        before = leftovers(settings)
        _assert_429(c.post("/api/maps", headers=ADMIN, files={"file": (cloud.name, cloud.read_bytes())}), 30)
        assert leftovers(settings) == before
        assert c.post("/api/maps", headers=make_key(settings, "admin"),
                      files={"file": (cloud.name, cloud.read_bytes())}).status_code == 202


def test_the_defaults_leave_room_for_sensors_and_are_documented():
    s = Settings()
    assert (s.rate_reports_per_s, s.rate_reports_burst) == (100.0, 1000)
    assert (s.rate_audio_per_s, s.rate_audio_burst) == (1.0, 120)
    assert (s.rate_uploads_per_s, s.rate_uploads_burst) == (0.1, 30)
    from tests.conftest import ROOT

    doc = (ROOT / "docs" / "reliability.md").read_text()
    for name in ("NAVTILES_RATE_REPORTS_PER_S", "NAVTILES_RATE_AUDIO_BURST", "NAVTILES_RATE_UPLOADS_PER_S"):
        assert name in doc


def test_the_429_is_in_the_openapi_of_the_limited_routes_only(tmp_path):
    spec = create_app(Settings(data_dir=tmp_path / "data")).openapi()
    limited = {(m.upper(), p) for p, ops in spec["paths"].items() for m, op in ops.items() if "429" in op["responses"]}
    assert limited == {("POST", "/api/reports"), ("POST", "/api/sensors/{sensor_id}/audio"), ("POST", "/api/maps"),
                       ("POST", "/api/maps/{map_id}/updates")}  # the uploads group: a map and its re-surveys
    op = spec["paths"]["/api/reports"]["post"]["responses"]["429"]
    assert op["headers"]["Retry-After"]["schema"] == {"type": "integer", "minimum": 1}
    assert op["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/ErrorBody"}
    assert RATE_LIMITED[429]["headers"]["Retry-After"]["schema"]["type"] == "integer"
