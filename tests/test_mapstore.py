"""The map store (server/mapstore.py), its cache (server/lru.py), the conditional-GET rules
(server/conditional.py) and the map directory's layout (tiles/layout.py) against deploy/nginx.conf:
on a synthetic five-cell map, no map build."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from schemas.errors import ConflictError, NotFoundError
from server.conditional import PREFERENCE, etag_matches, negotiate, select
from server.db import Database
from server.lru import LRU
from server.mapstore import MapStore
from tests.test_tile_serving import MAP_ID, NEIGHBORS, _register, _write_map
from tiles import layout as L
from tiles.cells import load_cell_content

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- the cache


def test_lru_drops_the_least_recently_used_beyond_its_entries():
    c: LRU[str, int] = LRU(max_entries=2)
    c.put("a", 1)
    c.put("b", 2)
    assert c.get("a") == 1  # a is now the most recent
    c.put("c", 3)
    assert (c.get("a"), c.get("b"), c.get("c"), len(c)) == (1, None, 3, 2)
    loads = []
    assert c.get_or_load("d", lambda: loads.append("d") or 4) == 4
    assert c.get_or_load("d", lambda: loads.append("again") or 5) == 4 and loads == ["d"]
    assert c.get("a") is None and c.get("c") == 3  # a was the least recent when d came


def test_lru_bounded_by_bytes_keeps_the_newest_alone():
    c: LRU[str, bytes] = LRU(max_bytes=10)
    c.put("a", b"12345")
    c.put("b", b"12345")
    assert c.bytes == 10 and len(c) == 2
    c.put("c", b"1")
    assert c.get("a") is None and c.bytes == 6
    c.put("b", b"123")  # a replaced value counts once
    assert c.bytes == 4
    c.put("big", b"x" * 50)  # larger than the bound: kept, alone
    assert len(c) == 1 and c.get("big") == b"x" * 50 and c.bytes == 50
    with pytest.raises(ValueError):
        LRU()


# --------------------------------------------------------------------------- conditional GETs


def test_if_none_match_uses_weak_comparison():
    assert etag_matches('"abc"', '"abc"')
    assert etag_matches('W/"abc"', '"abc"') and etag_matches('"abc"', 'W/"abc"') and etag_matches('W/"abc"', 'W/"abc"')
    assert etag_matches("*", '"abc"') and etag_matches(" * ", '"abc"')
    assert etag_matches('"x", W/"abc" , "y"', '"abc"') and etag_matches('"x",W/"abc"', '"abc"')
    assert not etag_matches('"abd"', '"abc"') and not etag_matches('"abc.gz"', '"abc"')
    assert not etag_matches("abc", '"abc"')  # a tag is quoted
    assert not etag_matches('"x", "y"', '"abc"') and not etag_matches("", '"abc"')
    assert etag_matches('"a,b"', '"a,b"')  # a comma inside a tag is part of it


def test_accept_encoding_q_values_refusals_and_identity():
    best = PREFERENCE[0]
    assert negotiate(None) == negotiate("") == negotiate("  ") == "identity"
    assert negotiate("gzip") == "gzip" and negotiate("GZIP") == "gzip" and negotiate("deflate, gzip") == "gzip"
    assert negotiate("*") == best and negotiate("gzip, *") == best
    assert negotiate("gzip;q=0.5, identity") == "identity"  # the higher q wins over the smaller coding
    assert negotiate("gzip;q=0.5, identity;q=0.4") == "gzip"
    assert negotiate("gzip;q=0") == "identity" and negotiate("gzip; q=0.000") == "identity"
    assert negotiate("*;q=0") == "identity" and negotiate("identity;q=0") == "identity"  # nothing left: identity
    assert negotiate("gzip;q=0, identity;q=0") == "identity"
    assert negotiate("gzip;q=bad") == "identity" and negotiate("gzip;q=7") == "gzip"
    assert negotiate("compress") == "identity"
    assert negotiate("*, gzip;q=0") == (best if best != "gzip" else "identity")
    # the tileset's files come in gzip or identity only
    assert negotiate("br, zstd", ("gzip", "identity")) == "identity"
    assert negotiate("br, zstd, gzip;q=0.1", ("gzip", "identity")) == "gzip"
    assert negotiate("*", ("gzip", "identity")) == "gzip"
    assert negotiate("*", ("identity",)) == "identity"


def test_select_tags_the_chosen_representation():
    tags = {"gzip": '"f.gz"', "identity": '"f"'}
    s = select("gzip", None, tags.__getitem__, ("gzip", "identity"))
    assert (s.coding, s.etag, s.not_modified) == ("gzip", '"f.gz"', False)
    assert select("gzip", 'W/"f.gz"', tags.__getitem__, ("gzip", "identity")).not_modified
    assert not select("identity", '"f.gz"', tags.__getitem__, ("gzip", "identity")).not_modified
    assert select("identity", "*", tags.__getitem__, ("gzip", "identity")).not_modified
    assert list(s.headers()) == ["ETag", "Cache-Control", "Vary"]


# --------------------------------------------------------------------------- readiness


@pytest.fixture
def store(tmp_path) -> MapStore:
    db = Database(tmp_path / "navtiles.sqlite3")
    db.migrate()
    maps = tmp_path / "maps"
    _write_map(maps / MAP_ID, seed=1)
    (maps / MAP_ID / L.NAV_DIR / L.NAV_LOD).write_bytes(b"")  # the marker of built navigation cells
    _register(db)
    return MapStore(maps, db)


def _job(store: MapStore, job_id: str, state: str, created_at: str = "2026-01-01T00:00:00.000Z") -> None:
    with store.db.transaction() as conn:
        conn.execute("INSERT INTO jobs (id, map_id, kind, state, created_at) VALUES (?, ?, 'build_nav', ?, ?)",
                     (job_id, MAP_ID, state, created_at))


def _set_state(store: MapStore, state: str) -> None:
    with store.db.transaction() as conn:
        conn.execute("UPDATE maps SET state = ? WHERE id = ?", (state, MAP_ID))


def _row(store: MapStore):
    with store.db.connect() as conn:
        return store.row(conn, MAP_ID)


def _code(fn) -> str:
    with pytest.raises(ConflictError) as e:
        fn()
    return e.value.code


def test_an_unknown_map_is_404(store):
    with store.db.connect() as conn, pytest.raises(NotFoundError) as e:
        store.row(conn, "map_0000000000000000")
    assert e.value.code == "map_not_found"
    with store.db.connect() as conn:
        assert store.admitted_content(conn, "map_0000000000000000") is None


def test_readiness_states_of_the_cell_content(store):
    content = store.content(_row(store))
    assert len(content.index.cells) == len(NEIGHBORS) and content.neighbors[1] == {0, 2}
    with store.db.connect() as conn:
        assert store.admitted_content(conn, MAP_ID) is content
    _set_state(store, "processing")
    assert _code(lambda: store.content(_row(store))) == "map_not_ready"
    assert _code(lambda: store.nav(_row(store))) == "map_not_ready"
    assert _code(lambda: store.planes(_row(store))) == "map_not_ready"
    with store.db.connect() as conn:
        assert store.admitted_content(conn, MAP_ID) is None
    _set_state(store, "ready")
    for state in ("queued", "running"):
        _job(store, f"job_{state}", state)
        assert _code(lambda: store.content(_row(store))) == "cells_not_ready"
        with store.db.connect() as conn:
            assert store.nav_job_state(conn, MAP_ID) == state
            assert store.admitted_content(conn, MAP_ID) is None
        with store.db.transaction() as conn:
            conn.execute("UPDATE jobs SET state = 'succeeded'")
    assert store.content(_row(store)) is content
    layout = store.layout(MAP_ID)
    os.replace(layout.content, layout.root / "elsewhere")  # cells, but no cell content
    assert store.cached_content(MAP_ID) is None
    assert _code(lambda: store.content(_row(store))) == "cell_tiles_not_built"
    layout.nav_lod.unlink()
    assert _code(lambda: store.content(_row(store))) == "cells_not_built"
    assert _code(lambda: store.nav(_row(store))) == "cells_not_built"
    _job(store, "job_z", "running", created_at="2027-01-01T00:00:00.000Z")
    assert _code(lambda: store.nav(_row(store))) == "cells_not_ready"


def test_the_latest_navigation_job_wins_ties_by_id(store):
    _job(store, "job_b", "running")
    _job(store, "job_a", "succeeded")  # created at the same instant, the smaller id: not the latest
    with store.db.connect() as conn:
        assert store.nav_job_state(conn, MAP_ID) == "running"
    assert _code(lambda: store.content(_row(store))) == "cells_not_ready"
    _job(store, "job_c", "succeeded")
    with store.db.connect() as conn:
        assert store.nav_job_state(conn, MAP_ID) == "succeeded"
    assert len(store.content(_row(store)).index.cells) == len(NEIGHBORS)
    _job(store, "job_0", "queued", created_at="2026-01-01T00:00:00.001Z")  # later by time beats any id
    with store.db.connect() as conn:
        assert store.nav_job_state(conn, MAP_ID) == "queued"


def test_a_rebuilt_index_is_loaded_again(store):
    first = store.content(_row(store))
    assert store.content(_row(store)) is first
    layout = store.layout(MAP_ID)
    before = layout.content_index.stat().st_mtime_ns
    _write_map(layout.root, seed=2)  # other sets: other files
    os.utime(layout.content_index, ns=(before + 10**9, before + 10**9))
    assert store.cached_content(MAP_ID) is None  # the loaded copy is of another version
    second = store.content(_row(store))
    assert second is not first and second.version != first.version
    assert [e.file for e in second.index.cells] == [e.file for e in load_cell_content(layout.content).cells]
    assert [e.file for e in second.index.cells] != [e.file for e in first.index.cells]
    assert store.cached_content(MAP_ID) is second


def test_cell_bytes_are_read_once_per_coding(store):
    content = store.content(_row(store))
    entry = content.index.cells[2]
    assert store.cached_bytes(content.index, entry, "gzip") is None
    gz = store.content_bytes(content.index, entry, "gzip")
    assert gz == content.index.read(entry, "gzip") and store.cached_bytes(content.index, entry, "gzip") is gz
    raw = store.content_bytes(content.index, entry, "identity")
    assert raw[:4] == b"glTF" and store.cached_bytes(content.index, entry, "identity") is raw


# --------------------------------------------------------------------------- the layout and nginx


def _nginx_cell_location() -> tuple[re.Pattern, str]:
    text = (ROOT / "deploy" / "nginx.conf").read_text()
    m = re.search(r'location ~ "(\^/tiles/[^"]*/cells/[^"]*)" \{(.*?)\n    \}', text, re.S)
    assert m is not None, "deploy/nginx.conf has no location for the cell tiles"
    alias = re.search(r"^\s*alias\s+(\S+);", m[2], re.M)
    assert alias is not None
    return re.compile(m[1].replace("(?<", "(?P<")), alias[1]


def test_nginx_serves_the_cell_links_the_layout_names(tmp_path):
    pattern, alias = _nginx_cell_location()
    # $tile_root: the map directory, or its `current` link once it serves a version >= 2 (docs/updates.md)
    assert alias == f"$tile_root/{L.CONTENT_DIR}/{L.CONTENT_CELLS}/$tile_rel"
    alias = alias.replace("$tile_root", "/data/maps/$tile_map")
    _write_map(tmp_path / MAP_ID, seed=3)
    content = tmp_path / MAP_ID / L.CONTENT_DIR
    index = load_cell_content(content)
    links = [L.cell_link(content, c) for c in range(len(index.cells))]
    links += [L.pair_link(content, L.CONTENT_TO, a, b) for a, b in index.deltas]
    links += [L.pair_link(content, L.CONTENT_UPGRADE, a, b) for a, b in index.upgrades or {}]
    assert len(links) == len(NEIGHBORS) + 2 * len(index.deltas)
    for link in links:
        # gzip_static: nginx sends the file's .gz beside the name the URL gives
        assert link.with_name(link.name + ".gz").is_file(), link
        url = f"/tiles/{MAP_ID}/" + link.relative_to(content).as_posix()
        m = pattern.fullmatch(url)
        assert m is not None, url
        served = alias.replace("/data/maps", str(tmp_path)).replace("$tile_map", m["tile_map"])
        assert Path(served.replace("$tile_rel", m["tile_rel"])) == link
    assert pattern.fullmatch(f"/tiles/{MAP_ID}/cells/0/sideways/1.glb") is None


def test_the_layout_is_one_set_of_names():
    lay = L.MapLayout("/m")
    assert lay.content == Path("/m") / L.CONTENT_DIR and lay.content_index.name == L.CONTENT_INDEX
    assert lay.nav_lod == Path("/m/nav/lod.npz") and lay.tileset == Path("/m/tiles/tileset.json")
    assert L.partial(lay.nav) == Path("/m/nav.partial")
    paths = [lay.cloud_meta, lay.planes_file, lay.meshes_file, lay.tileset, lay.nav_cells, lay.nav_triangles,
             lay.nav_pvs, lay.nav_lod, lay.content_index]
    assert len({p.relative_to("/m") for p in paths}) == len(paths)
