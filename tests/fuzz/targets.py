"""The fuzz harnesses: per parser, what one input is fed to and which errors are the parser's own.

A harness's ``open()`` is a context manager yielding ``one(data: bytes) -> None`` that feeds ``data``
to the parser the way the server does. ``one`` returns normally for a result or for the parser's own
clear error (an :class:`~schemas.errors.InputError` whose body the server can send as a 4xx); any other
exception, and a result that breaks the parser's documented shape (:class:`BrokenResult`), propagates:
that is a finding. Modules are imported inside ``open()`` so that atheris instruments them.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path

One = Callable[[bytes], None]


class BrokenResult(AssertionError):
    """A parser returned without error, but its result breaks what the parser promises."""


@dataclass(frozen=True)
class Harness:
    """name: the harness (and corpus folder) name; instrument: module prefixes atheris instruments;
    max_len: the longest input the fuzzer makes (bytes); dictionary: tokens libFuzzer splices into
    inputs (keywords and boundary values whose comparisons coverage cannot lead it to)."""

    name: str
    what: str
    open: Callable[[], AbstractContextManager[One]]
    instrument: tuple[str, ...]
    max_len: int = 16_384
    dictionary: tuple[bytes, ...] = ()


SCRATCH_ENV = "NAVTILES_FUZZ_TMP"


def memory_tmp() -> str | None:
    """``/dev/shm`` where the machine has it writable (files there stay in memory), else None."""
    shm = Path("/dev/shm")
    return str(shm) if shm.is_dir() and os.access(shm, os.W_OK) else None


@contextmanager
def scratch_dir() -> Iterator[Path]:
    """A temporary folder for the inputs, inside ``$NAVTILES_FUZZ_TMP`` when the runner set it (the
    runner removes that folder: a fuzzing process ends in ``exit()`` without Python's clean-up)."""
    with tempfile.TemporaryDirectory(prefix="navtiles-fuzz-", dir=os.environ.get(SCRATCH_ENV) or memory_tmp()) as d:
        yield Path(d)


def check_own_error(exc: BaseException) -> None:
    """An InputError the server answers with: a 4xx status, a snake_case code, a message, and a body
    that serialises to JSON (``server/errors.py`` sends ``body().model_dump()`` as it is)."""
    status, code = getattr(exc, "status", None), getattr(exc, "code", None)
    if not isinstance(status, int) or not 400 <= status < 500:
        raise BrokenResult(f"error status {status!r} is not a 4xx") from exc
    if not isinstance(code, str) or not code or not code.replace("_", "").isalnum() or code != code.lower():
        raise BrokenResult(f"error code {code!r} is not snake_case") from exc
    if not isinstance(getattr(exc, "message", None), str) or not exc.message:
        raise BrokenResult("the error has no message") from exc
    try:
        json.dumps(exc.body().model_dump())
    except (TypeError, ValueError) as e:
        raise BrokenResult(f"the error body is not JSON: {e}") from exc


# ------------------------------------------------------------------------------------ point clouds


def _check_cloud(cloud) -> None:
    import numpy as np

    from workers.io import SUPPORTED_FORMATS

    xyz = cloud.xyz
    if not isinstance(xyz, np.ndarray) or xyz.dtype != np.float64 or xyz.ndim != 2 or xyz.shape[1] != 3:
        raise BrokenResult(f"xyz is {type(xyz).__name__} {getattr(xyz, 'dtype', '')} {getattr(xyz, 'shape', '')}")
    if xyz.shape[0] == 0:
        raise BrokenResult("a cloud of 0 points was returned instead of empty_file")
    if cloud.rgb is not None and (cloud.rgb.dtype != np.uint8 or cloud.rgb.shape != xyz.shape):
        raise BrokenResult(f"rgb is {cloud.rgb.dtype} {cloud.rgb.shape} for xyz {xyz.shape}")
    if cloud.units not in (None, "m", "ft", "us-ft"):
        raise BrokenResult(f"units {cloud.units!r}")
    if cloud.source_format not in SUPPORTED_FORMATS or not isinstance(cloud.dropped, int) or cloud.dropped < 0:
        raise BrokenResult(f"source_format {cloud.source_format!r}, dropped {cloud.dropped!r}")


def _cloud_harness(ext: str) -> Callable[[], AbstractContextManager[One]]:
    @contextmanager
    def open_() -> Iterator[One]:
        from schemas.errors import InputError
        from workers.ingest import Limits, prepare_cloud
        from workers.io import detect_format, read_point_cloud

        limits = Limits()  # the server's defaults (50 M points)
        filename = f"cloud.{ext}"
        with scratch_dir() as d:
            path = d / f"upload.{ext}"

            def one(data: bytes) -> None:
                path.write_bytes(data)
                try:  # what server/ingest.py create_map_from_file does before storing anything
                    cloud = read_point_cloud(path, fmt=detect_format(filename), max_points=limits.max_points,
                                             name=filename)
                    _check_cloud(cloud)
                    prepare_cloud(cloud, None, limits=limits)
                except InputError as e:
                    check_own_error(e)

            yield one

    return open_


# --------------------------------------------------------------------------------------------- OBJ


@contextmanager
def _obj() -> Iterator[One]:
    import numpy as np

    from schemas.errors import InputError
    from workers.io.obj import read_obj

    with scratch_dir() as d:
        path = d / "mesh.obj"

        def one(data: bytes) -> None:
            path.write_bytes(data)
            try:
                mesh = read_obj(path)
            except InputError as e:
                check_own_error(e)
                return
            v, f, o = mesh.vertices, mesh.faces, mesh.objects
            if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or o.shape != (f.shape[0],):
                raise BrokenResult(f"shapes vertices {v.shape} faces {f.shape} objects {o.shape}")
            if len(f) and (f.min() < 0 or f.max() >= len(v)):
                raise BrokenResult("a face index is out of range")
            if len(o) and (o.min() < 0 or o.max() >= len(mesh.names)):
                raise BrokenResult("an object index is out of range")
            if not np.isfinite(v).all():
                raise BrokenResult("non-finite vertices")

        yield one


# ------------------------------------------------------------------------------------------- audio


@contextmanager
def _audio() -> Iterator[One]:
    import numpy as np

    from schemas.errors import InputError
    from workers.acoustic.audio import load_audio

    def one(data: bytes) -> None:
        try:  # server/routers/audio.py passes the upload's bytes
            samples, sr = load_audio(data, name="clip.wav")
        except InputError as e:
            check_own_error(e)
            return
        if not isinstance(samples, np.ndarray) or samples.dtype != np.float32 or samples.ndim != 1:
            raise BrokenResult(f"samples are {type(samples).__name__} {getattr(samples, 'shape', '')}")
        if samples.size == 0 or not np.isfinite(samples).all() or not isinstance(sr, int) or sr <= 0:
            raise BrokenResult(f"{samples.size} samples at {sr!r} Hz, finite={np.isfinite(samples).all()}")

    yield one


# -------------------------------------------------------------------------------------- JSON bodies

JSON_KEY = "nt_fuzz_bootstrap_key_0123456789"
# off, so that every input reaches the route's own checks however fast the fuzzer sends them
NO_RATE_LIMITS = {"rate_reports_per_s": 0, "rate_audio_per_s": 0, "rate_uploads_per_s": 0}
JSON_SENSOR = {"id": "s1", "kind": "acoustic+radiation", "position": {"x": 1.0, "y": 2.0, "z": 3.0}}
# the first byte of an input picks the body; the rest is the body's bytes
JSON_BODIES = ("sensor", "reports", "reports_ingest", "stream_plan", "missing", "tour", "tour_simulate")
JSON_TOUR = {"start": {"x": 0, "y": 0, "heading": 0}, "planner": "greedy",
             "sensors": [{"id": "a", "x": 100, "y": 0, "data_bytes": 20000, "rate_bps": 20000, "comm_radius_m": 50},
                         {"x": 0, "y": 200, "data_bytes": 5000, "rate_bps": 9600, "comm_radius_m": 80}],
             "sensor_ids": ["s1"], "vehicle": {"kind": "fixed_wing", "speed_mps": 15, "turn_radius_m": 30}}


def _model_body(model, body: bytes) -> None:
    """A body validated as FastAPI does (``fastapi/routing.py``): ``json.loads`` (JSONDecodeError: 422, any
    other failure: 400), then the model (ValidationError: 422)."""
    from pydantic import ValidationError

    try:
        value = json.loads(body)  # Starlette's Request.json()
    except Exception:  # noqa: BLE001 - FastAPI answers every failure here with 422 or 400
        return
    try:
        parsed = model.model_validate(value)
    except ValidationError:
        return
    again = model.model_validate_json(parsed.model_dump_json(by_alias=True))
    if again != parsed:  # what the server parsed is what it would send or log back
        raise BrokenResult(f"{model.__name__} does not survive its own JSON: {parsed!r} -> {again!r}")


@contextmanager
def _json() -> Iterator[One]:
    """POST /api/sensors, /api/reports (admin and an ingest key), /api/tours and a stored tour's
    /simulate through the real app; the stream bodies (whose routes need a built map) through their
    models."""
    from fastapi.testclient import TestClient

    from schemas.errors import ErrorBody
    from schemas.stream import MissingRequest, StreamPlanRequest
    from server.app import create_app
    from server.auth import create_key
    from server.db import Database
    from server.settings import Settings

    with scratch_dir() as d:
        settings = Settings(data_dir=d / "data", bootstrap_key=JSON_KEY, workers=0, audio_workers=0, nav=False,
                            **NO_RATE_LIMITS)
        db = Database(settings.db_path)
        db.migrate()
        with db.transaction() as conn:
            ingest_key, _ = create_key(conn, "ingest", sensor_ids=["s1"])
        admin = {"Authorization": f"Bearer {JSON_KEY}", "Content-Type": "application/json"}
        ingest = {"Authorization": f"Bearer {ingest_key}", "Content-Type": "application/json"}
        with TestClient(create_app(settings)) as client:
            client.post("/api/sensors", json=JSON_SENSOR, headers=admin).raise_for_status()
            tour = client.post("/api/tours", json=JSON_TOUR, headers=admin)
            tour.raise_for_status()
            urls = {"sensor": "/api/sensors", "reports": "/api/reports", "reports_ingest": "/api/reports",
                    "tour": "/api/tours", "tour_simulate": f"/api/tours/{tour.json()['id']}/simulate"}

            def one(data: bytes) -> None:
                if not data:
                    return
                body, which = data[1:], JSON_BODIES[data[0] % len(JSON_BODIES)]
                if which == "stream_plan":
                    _model_body(StreamPlanRequest, body)
                    return
                if which == "missing":
                    _model_body(MissingRequest, body)
                    return
                url = urls[which]
                r = client.post(url, content=body, headers=ingest if which == "reports_ingest" else admin)
                if r.status_code >= 500 or r.status_code < 200 or r.status_code == 429:  # limits are off
                    raise BrokenResult(f"{url} answered {r.status_code}: {r.text[:300]}")
                if r.status_code >= 400:
                    ErrorBody.model_validate(r.json())
                    return
                _read_back(client, db, which, json.loads(body), r.json(), admin)

            yield one


def _read_back(client, db, which: str, sent, answer: dict, admin: dict) -> None:
    """What was stored can be read again: a registered sensor from GET /api/sensors/{id}; each report
    of an accepted batch as /api/events, its GeoJSON and the live stream show it (the routes' own
    conversions of the stored rows), and its sensor's status."""
    from server.events.rows import COLUMNS as _COLUMNS
    from server.events.rows import event_from_row
    from server.events.sse import sse_frame
    from server.routers.events import feature

    if which in ("sensor", "tour"):
        path = f"/api/{'sensors' if which == 'sensor' else 'tours'}/{answer['id']}"
        r = client.get(path, headers=admin)
        if r.status_code != 200 or (which == "tour" and r.json() != answer):
            raise BrokenResult(f"{which} {answer['id']!r} was created but GET answers {r.status_code}: {r.text[:300]}")
        return
    if which == "tour_simulate":
        return
    ids = [e["id"] for e in sent["reports"]]
    with db.connect() as conn:
        rows = conn.execute(f"SELECT {_COLUMNS} FROM events WHERE report_id IN ({','.join('?' * len(ids))})",
                            ids).fetchall()
    if len(rows) < answer["accepted"]:
        raise BrokenResult(f"{answer['accepted']} reports accepted, {len(rows)} stored")
    for row in rows:
        event = event_from_row(row)
        event.model_dump_json()
        sse_frame(event)
        feature(event).model_dump_json()
    for sensor in sorted({e["sensor_id"] for e in sent["reports"]}):
        r = client.get(f"/api/sensors/{sensor}", headers=admin)
        if r.status_code != 200:
            raise BrokenResult(f"sensor {sensor!r} got reports but GET answers {r.status_code}: {r.text[:300]}")


# ------------------------------------------------------------------- query strings, headers, forms
# the first byte of an input picks the parser; the rest (as UTF-8) is its text
PARAM_TARGETS = ("time", "start_time", "cursor", "cursor_json", "last_event_id", "sigma", "name")


@contextmanager
def _params() -> Iterator[One]:
    """The same text parsers as ``queries``, called directly (a thousand times faster than a request),
    each with what the server does next with a value it accepted: an RFC 3339 time (reports, event
    filters) is stored as microseconds and must be shown again as the same instant; a clip's start time
    is stored as text that parses back; a cursor gives (int, str); a Last-Event-ID a seq >= 0; sigma a
    number in (0, 1]; a map name 1..MAX_NAME characters."""
    import base64
    from datetime import UTC

    from schemas.errors import InputError
    from schemas.reports import parse_rfc3339
    from server.events import EventFilter, decode_cursor, format_us, to_us
    from server.ingest import MAX_NAME, clean_name, parse_sigma
    from server.routers.audio import parse_start_time
    from server.routers.events import _after_seq

    filt = EventFilter()
    fingerprint = filt.fingerprint()

    def time_round_trip(t) -> None:
        us = to_us(t)
        shown = format_us(us)
        if to_us(parse_rfc3339(shown)) != us or parse_rfc3339(shown) != t.astimezone(UTC):
            raise BrokenResult(f"{t.isoformat()} is stored as {us} us and shown as {shown}")

    def one(data: bytes) -> None:
        if not data:
            return
        rest, which = data[1:], PARAM_TARGETS[data[0] % len(PARAM_TARGETS)]
        text = rest.decode("utf-8", "replace")
        try:
            if which == "time":
                try:
                    t = parse_rfc3339(text)
                except ValueError:  # pydantic turns it into a 422 naming the field
                    return
                time_round_trip(t)
            elif which == "start_time":
                time_round_trip(parse_rfc3339(parse_start_time(text)))
            elif which in ("cursor", "cursor_json"):
                cursor = text
                if which == "cursor_json":
                    try:
                        value = json.loads(rest)
                    except Exception:  # noqa: BLE001 - then the bytes themselves are the cursor's JSON
                        value = None
                    if isinstance(value, dict):
                        value = {"o": "asc", **value, "f": fingerprint}
                    raw = rest if value is None else json.dumps(value).encode()
                    cursor = base64.urlsafe_b64encode(raw).decode().rstrip("=")
                t, i = decode_cursor(cursor, filt, "asc")
                if type(t) is not int or not isinstance(i, str):
                    raise BrokenResult(f"cursor gave ({t!r}, {i!r})")
            elif which == "last_event_id":
                seq = _after_seq(text, None)
                if seq is not None and (type(seq) is not int or seq < 0):
                    raise BrokenResult(f"Last-Event-ID {text!r} gave seq {seq!r}")
            elif which == "sigma":
                sigma = parse_sigma(text)
                if sigma is not None and not 0.0 < sigma <= 1.0:
                    raise BrokenResult(f"sigma_m {text!r} gave {sigma!r}")
            else:
                name = clean_name(text, "cloud.xyz")
                if not isinstance(name, str) or not 1 <= len(name) <= MAX_NAME or name != name.strip():
                    raise BrokenResult(f"name {text!r} gave {name!r}")
        except InputError as e:
            check_own_error(e)

    yield one



# the first byte of an input picks what the rest is
QUERY_TARGETS = ("events_query", "geojson_query", "cursor_json", "cursor_raw", "last_event_id", "audio_form",
                 "map_form")
QUERY_REPORTS = 5


@contextmanager
def _queries() -> Iterator[One]:
    """What the routes parse outside JSON bodies, through the real app: the event queries' strings
    (times, filters, limits, cursors: raw ones and well-formed ones carrying fuzzed JSON), the stream's
    Last-Event-ID, and the upload forms' fields (audio start_time; a map's name, units and sigma_m)."""
    import base64
    from urllib.parse import quote

    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.events import EventFilter
    from server.settings import Settings

    with scratch_dir() as d:
        settings = Settings(data_dir=d / "data", bootstrap_key=JSON_KEY, workers=0, audio_workers=0, nav=False,
                            **NO_RATE_LIMITS)
        admin = {"Authorization": f"Bearer {JSON_KEY}"}
        fingerprint = EventFilter().fingerprint()
        with TestClient(create_app(settings)) as client:
            client.post("/api/sensors", json=JSON_SENSOR, headers=admin).raise_for_status()
            reports = [{"id": f"p{i}", "sensor_id": "s1", "time": f"2026-05-01T12:00:0{i}Z", "type": "radiation",
                        "cpm": 10 + i} for i in range(QUERY_REPORTS)]
            client.post("/api/reports", json={"reports": reports}, headers=admin).raise_for_status()

            def one(data: bytes) -> None:
                if not data:
                    return
                rest, which = data[1:], QUERY_TARGETS[data[0] % len(QUERY_TARGETS)]
                text = rest.decode("utf-8", "replace")
                if which in ("events_query", "geojson_query"):
                    path = "/api/events" if which == "events_query" else "/api/events.geojson"
                    r = client.get(f"{path}?{quote(text, safe='=&%+:')}", headers=admin)
                elif which in ("cursor_json", "cursor_raw"):
                    cursor = text
                    if which == "cursor_json":  # a cursor of ours in form, with the fuzzed values inside
                        try:
                            value = json.loads(rest)
                        except Exception:  # noqa: BLE001 - then the bytes themselves are the cursor's JSON
                            value = None
                        if isinstance(value, dict):
                            value = {"o": "asc", **value, "f": fingerprint}
                        raw = rest if value is None else json.dumps(value).encode()
                        cursor = base64.urlsafe_b64encode(raw).decode().rstrip("=")
                    r = client.get("/api/events", params={"cursor": cursor, "limit": 2}, headers=admin)
                elif which == "last_event_id":
                    value = rest.translate(None, b"\r\n\x00").strip()  # what a header line can carry
                    r = client.get("/api/events/stream", params={"timeout_s": 0.01, "max_events": 1},
                                   headers={**admin, "Last-Event-ID": value})
                    r2 = client.get("/api/events/stream", params={"timeout_s": 0.01, "max_events": 1, "after": text},
                                    headers=admin)
                    _status(r2, "/api/events/stream?after=")
                elif which == "audio_form":  # the clip is no audio and the map's file empty: only the
                    # fields are checked before the file is refused
                    r = client.post("/api/sensors/s1/audio", headers=admin, data={"start_time": text},
                                    files={"file": ("clip.wav", b"RIFF....WAVE", "audio/wav")})
                else:
                    fields = (text.split("\x00") + ["", "", ""])[:3]
                    form = {k: v for k, v in zip(("name", "units", "sigma_m"), fields, strict=True) if v}
                    r = client.post("/api/maps", headers=admin, data=form,
                                    files={"file": ("cloud.xyz", b"", "text/plain")})
                _status(r, which)
                if r.status_code < 400 and which in ("audio_form", "map_form"):
                    raise BrokenResult(f"{which} stored a file that cannot be read: {r.status_code} {r.text[:200]}")

            yield one


FORM_BOUNDARY = "fuzzb0undary"
FORM_ROUTES = ("/api/maps", "/api/sensors/s1/audio")


@contextmanager
def _forms() -> Iterator[One]:
    """Raw multipart bodies (part headers, file names, fields and file bytes all fuzzed) to the two
    upload routes through the app: the multipart parser, the routes' form handling and, behind them,
    the readers. A map that is created is deleted again, so the data directory stays small."""
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    with scratch_dir() as d:
        settings = Settings(data_dir=d / "data", bootstrap_key=JSON_KEY, workers=0, audio_workers=0, nav=False,
                            **NO_RATE_LIMITS)
        headers = {"Authorization": f"Bearer {JSON_KEY}",
                   "Content-Type": f"multipart/form-data; boundary={FORM_BOUNDARY}"}
        with TestClient(create_app(settings)) as client:
            client.post("/api/sensors", json=JSON_SENSOR, headers={"Authorization": headers["Authorization"]}
                        ).raise_for_status()

            def one(data: bytes) -> None:
                if not data:
                    return
                route = FORM_ROUTES[data[0] % len(FORM_ROUTES)]
                r = client.post(route, content=data[1:], headers=headers)
                _status(r, route)
                if r.status_code == 202 and route == "/api/maps":
                    gone = client.delete(f"/api/maps/{r.json()['map_id']}", headers=headers)
                    if gone.status_code not in (200, 204):
                        raise BrokenResult(f"a map just created cannot be deleted: {gone.status_code} {gone.text[:200]}")

            yield one


def _status(r, what: str) -> None:
    """A 2xx, or a 4xx with the error body; never a 5xx."""
    from schemas.errors import ErrorBody

    if r.status_code >= 500 or r.status_code < 200 or r.status_code == 429:  # limits are off: 429 is wrong
        raise BrokenResult(f"{what} answered {r.status_code}: {r.text[:300]}")
    if r.status_code >= 400:
        ErrorBody.model_validate(r.json())


# ------------------------------------------------------------------------------- ferry and XBee


def _pieces(data: bytes) -> list[bytes]:
    """``data`` cut the way serial reads may cut it: piece sizes cycling through 1..n, n from the first byte."""
    n = data[0] % 23 + 1 if data else 1
    out, i, k = [], 0, 0
    while i < len(data):
        size = k % n + 1
        out.append(data[i:i + size])
        i, k = i + size, k + 1
    return out


FERRY_MAX_SLOTS = 64 * 0xFFFF
"""Most chunk slots the UAV's receiver may hold, whatever it is sent (64 files of the most chunks)."""


@contextmanager
def _ferry() -> Iterator[One]:
    """The protocol's frames (workers/ferry/frames.py) as the UAV receives them: one packet through
    ``decode_frame`` (a frame that decodes encodes to the same bytes), the bytes as a stream through
    ``FrameDecoder`` (the same messages and counts however the stream is cut; every byte is a
    message's, skipped, or still buffered), and the messages through the UAV's ``Receiver`` (whatever
    it answers can be sent, and what it holds stays bounded)."""
    from workers.ferry.arq import Receiver
    from workers.ferry.frames import FrameDecoder, FrameError, decode_frame, encode_frame

    def one(data: bytes) -> None:
        try:
            msg = decode_frame(data)
        except FrameError:
            pass
        else:
            if encode_frame(msg) != data:
                raise BrokenResult(f"{msg!r} decoded from {data.hex()} encodes to {encode_frame(msg).hex()}")
        whole = FrameDecoder()
        msgs = whole.feed(data)
        split = FrameDecoder()
        got = [m for piece in _pieces(data) for m in split.feed(piece)]
        if got != msgs or (split.rejected, split.skipped) != (whole.rejected, whole.skipped):
            raise BrokenResult(f"cut in pieces: {len(got)} messages, {split.rejected} rejected, {split.skipped} "
                               f"skipped; whole: {len(msgs)}, {whole.rejected}, {whole.skipped}")
        used = sum(len(encode_frame(m)) for m in msgs)
        if used + whole.skipped + len(whole._buf) != len(data):
            raise BrokenResult(f"{used} bytes of messages + {whole.skipped} skipped + {len(whole._buf)} "
                               f"buffered != {len(data)}")
        receiver = Receiver()
        for k, m in enumerate(msgs):
            for answer in receiver.step(0.05 * k, [m]):
                encode_frame(answer)  # FrameError here: the UAV would answer with a frame it cannot send
            slots = sum(len(inc.received) for inc in receiver.partial.values())
            if slots > FERRY_MAX_SLOTS:  # each 18-byte Start_Transfer may claim 65,535 chunk slots
                raise BrokenResult(f"the receiver holds {len(receiver.partial)} partial transfers, {slots} chunk "
                                   f"slots, after {k + 1} messages")
        for answer in receiver.step(0.05 * len(msgs) + 10.0):
            encode_frame(answer)

    yield one


@contextmanager
def _xbee() -> Iterator[One]:
    """XBee API frames (workers/ferry/xbee.py) as the UAV's host reads them from the radio, in API mode 1
    and 2 (escaped): one frame through ``decode_api_frame`` and ``parse_frame_data`` (what decodes
    re-encodes to the same frame data), the bytes as a serial stream through ``ApiFrameDecoder`` (the
    same frames however the reads cut it), and the RF data of each Receive Packet on to the protocol's
    ``FrameDecoder``."""
    from workers.ferry import xbee
    from workers.ferry.frames import FrameDecoder, FrameError, encode_frame

    def one(data: bytes) -> None:
        for escaped in (False, True):
            try:
                fd = xbee.decode_api_frame(data, escaped=escaped)
            except xbee.XBeeError:
                continue
            again = xbee.encode_api_frame(fd, escaped=escaped)
            if xbee.decode_api_frame(again, escaped=escaped) != fd or (not escaped and again != data):
                raise BrokenResult(f"frame data {fd.hex()} from {data.hex()} re-encodes to {again.hex()}")
        try:
            frame = xbee.parse_frame_data(data[1:])
        except xbee.XBeeError:
            pass
        else:
            if frame.frame_data() != data[1:]:
                raise BrokenResult(f"{frame!r} from {data[1:].hex()} gives frame data {frame.frame_data().hex()}")
            if xbee.decode(xbee.encode(frame, escaped=True), escaped=True) != frame:
                raise BrokenResult(f"{frame!r} does not survive its own escaped encoding")
        escaped = bool(data[:1]) and data[0] & 1 == 1
        whole = xbee.ApiFrameDecoder(escaped=escaped)
        frames = whole.feed(data)
        split = xbee.ApiFrameDecoder(escaped=escaped)
        got = [f for piece in _pieces(data) for f in split.feed(piece)]
        if got != frames or split.rejected != whole.rejected:
            raise BrokenResult(f"cut in pieces: {len(got)} frames, {split.rejected} rejected; whole: {len(frames)}, "
                               f"{whole.rejected}")
        radio = FrameDecoder()
        for fd in frames:
            if xbee.decode_api_frame(xbee.encode_api_frame(fd, escaped=escaped), escaped=escaped) != fd:
                raise BrokenResult(f"frame data {fd.hex()} does not survive its own encoding")
            try:
                frame = xbee.parse_frame_data(fd)
            except FrameError:
                continue
            if isinstance(frame, xbee.ReceivePacket):
                for msg in radio.feed(frame.data):
                    encode_frame(msg)

    yield one


# --------------------------------------------------------------------------------------- the table

# times at the ends of what datetime holds, offsets that carry them past it, odd digits and numbers
_TIME_WORDS = (b"0001-01-01T00:00:00", b"9999-12-31T23:59:59", b"+23:59", b"-23:59", b"+00:00", b"Z", b".999999",
               b"T", b"1970-01-01", b"2026-05-01T12:00:00Z")
_NUMBER_WORDS = (b"1e308", b"-1e308", b"1e309", b"NaN", b"Infinity", b"-0", b"18446744073709551616",
                 b"9223372036854775807", b"-9223372036854775809", "\u00b2".encode(), "\u0663".encode(), b"0x10",
                 b"1_000")
_JSON_WORDS = (b'"reports":', b'"sensor_id":', b'"time":', b'"type":', b'"acoustic_event"', b'"radiation"',
               b'"position":', b'"lat":', b'"lon":', b'"alt":', b'"x":', b'"label":', b'"confidence":',
               b'"cpm":', b'"battery_v":', b'"battery_pct":', b'"kind":', b'"map_id":', b'"comm_radius_m":',
               b'"cpm_per_usv_h":', b'"start":', b'"heading":', b'"vehicle":', b'"fixed_wing"', b'"quadrotor"',
               b'"planner":', b'"turn_radius_m":', b'"data_bytes":', b'"rate_bps":', b'"sensor_ids":',
               b'"chunk_bytes":', b'"altitude_m":', b'"link":', b'"path":', b'"speed_mps":', b'"features":', b'"lods":', b'"ahead":',
               b"null", b"true", b"[[[[[[[[", b'{"":{"":{"":', b'"\\ud800"')
_PLY_WORDS = (b"ply\n", b"format ascii 1.0\n", b"format binary_little_endian 1.0\n", b"format binary_big_endian 1.0\n",
              b"element vertex ", b"element face ", b"property float ", b"property double ", b"property uchar ",
              b"property list uchar int ", b"end_header\n", b"comment ", b"red", b"green", b"blue", b"x", b"y", b"z")
_PCD_WORDS = (b"VERSION 0.7\n", b"FIELDS ", b"SIZE ", b"TYPE ", b"COUNT ", b"WIDTH ", b"HEIGHT ", b"VIEWPOINT ",
              b"POINTS ", b"DATA ascii\n", b"DATA binary\n", b"DATA binary_compressed\n", b" rgb", b" rgba", b" F",
              b" U", b" I", b" 4", b" 8")
_TEXT_WORDS = (b",", b";", b"\t", b" ", b"\n", b"\r\n", b"#", b"//", b"x,y,z", b"x y z r g b", b"1,5", b"nan", b"inf",
               b"-", b"e", b"1e400")
_OBJ_WORDS = (b"v ", b"vt ", b"vn ", b"f ", b"o ", b"g ", b"usemtl ", b"mtllib ", b"/", b"//", b"-1", b"\\\n")
_FORM_WORDS = (b"--fuzzb0undary\r\n", b"--fuzzb0undary--\r\n", b"\r\n\r\n", b"Content-Disposition: form-data; ",
               b'name="file"; ', b'filename="', b'name="name"', b'name="units"', b'name="sigma_m"',
               b'name="start_time"', b"Content-Type: ", b"application/octet-stream", b".las", b".laz", b".ply",
               b".pcd", b".xyz", b".csv", b".npy", b".wav", b".flac", b".ogg", b"\x00", b"%00", b"..", b"/", b"\\")
_FERRY_WORDS = (b"\x55\xaa", b"\x55\xaa\x00", b"\xff\xff", b"\x01", b"\x02", b"\x04", b"\x05", b"\x06",
                b"\x07", b"\x00\x00", b"\x00\x01")
_XBEE_WORDS = (b"\x7e", b"\x7d", b"\x7d\x5e", b"\x7d\x5d", b"\x7d\x31", b"\x7d\x33", b"\x11", b"\x13", b"\x08",
               b"\x10", b"\x8b", b"\x90", b"\x00\x00\x00\x00\x00\x00\xff\xff", b"\xff\xfe", b"\x55\xaa")
_PARAM_WORDS = (b"since=", b"until=", b"label=", b"sensor_id=", b"source=", b"type=", b"min_confidence=",
                b"limit=", b"cursor=", b"order=", b"&", b"%2B", b"%00", b"%ff", b'"t":', b'"i":', b'"o":', b'"f":',
                b'"desc"', b"ft", b"us-ft", b"m", b"\x00")

_CLOUD = ("workers.io", "workers.ingest", "schemas")
HARNESSES: dict[str, Harness] = {h.name: h for h in (
    Harness("las", "LAS through read_point_cloud + prepare_cloud", _cloud_harness("las"), _CLOUD + ("laspy",)),
    Harness("laz", "LAZ through read_point_cloud + prepare_cloud", _cloud_harness("laz"), _CLOUD + ("laspy",)),
    Harness("ply", "PLY (ascii, binary LE/BE)", _cloud_harness("ply"), _CLOUD,
            dictionary=_PLY_WORDS + _NUMBER_WORDS),
    Harness("pcd", "PCD (ascii, binary, binary_compressed)", _cloud_harness("pcd"), _CLOUD,
            dictionary=_PCD_WORDS + _NUMBER_WORDS),
    Harness("xyz", "XYZ/CSV text (whitespace, comma, semicolon)", _cloud_harness("xyz"), _CLOUD,
            dictionary=_TEXT_WORDS + _NUMBER_WORDS),
    Harness("npy", "NPY arrays (plain and structured)", _cloud_harness("npy"), _CLOUD),
    Harness("obj", "Wavefront OBJ meshes (read_obj)", _obj, ("workers.io.obj", "schemas"),
            dictionary=_OBJ_WORDS + _NUMBER_WORDS),
    Harness("audio", "audio decoding (load_audio on the upload's bytes)", _audio,
            ("workers.acoustic.audio", "soundfile", "schemas"), max_len=32_768),
    Harness("json", "JSON bodies: sensors, reports and tours through the app, stream bodies through their models",
            _json, ("schemas", "server.routers.reports", "server.routers.sensors", "server.routers.tours",
                    "server.events"),
            dictionary=_JSON_WORDS + _TIME_WORDS + _NUMBER_WORDS),
    Harness("params", "the text parsers of queries, headers and form fields, called directly", _params,
            ("schemas", "server.events", "server.ingest", "server.routers.audio", "server.routers.events"),
            max_len=4096, dictionary=_PARAM_WORDS + _TIME_WORDS + _NUMBER_WORDS + _JSON_WORDS),
    Harness("forms", "raw multipart bodies to the map and audio upload routes through the app", _forms,
            ("server.routers.maps", "server.routers.audio", "server.ingest", "server.bodylimit", "workers.io",
             "workers.acoustic.audio", "schemas"), max_len=8192, dictionary=_FORM_WORDS + _TEXT_WORDS),
    Harness("ferry", "ferry protocol frames: decode_frame, FrameDecoder streams, the UAV's Receiver", _ferry,
            ("workers.ferry",), max_len=4096, dictionary=_FERRY_WORDS),
    Harness("xbee", "XBee API frames (modes 1 and 2): decode, parse, ApiFrameDecoder streams, Receive Packets on",
            _xbee, ("workers.ferry",), max_len=4096, dictionary=_XBEE_WORDS),
    Harness("queries", "query strings, cursors, Last-Event-ID and upload form fields through the app", _queries,
            ("schemas", "server.routers.events", "server.routers.audio", "server.routers.maps", "server.events",
             "server.ingest"), max_len=4096, dictionary=_PARAM_WORDS + _TIME_WORDS + _NUMBER_WORDS + _JSON_WORDS),
)}
