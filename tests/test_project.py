"""Project-level checks: migrations, generated files in sync, CLI wiring, README (the compose file:
tests/test_deploy.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from server.cli import parser
from server.db import Database, migrations
from tests.conftest import ROOT


def test_migrations_are_numbered_and_idempotent(tmp_path):
    known = migrations()
    assert [v for v, _, _ in known] == list(range(1, len(known) + 1))
    db = Database(tmp_path / "x.sqlite3")
    assert db.migrate() == len(known)
    assert db.migrate() == len(known)
    with db.connect() as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {"api_keys", "maps", "jobs"} <= tables


def test_newer_database_is_refused(tmp_path):
    db = Database(tmp_path / "x.sqlite3")
    db.migrate()
    with db.connect() as conn:
        conn.execute("PRAGMA user_version = 999")
    try:
        db.migrate()
    except RuntimeError as exc:
        assert "upgrade navtiles" in str(exc)
    else:
        raise AssertionError("a database from a newer navtiles was accepted")


def test_generated_files_are_in_sync():
    r = subprocess.run([sys.executable, "-m", "server.schemagen", "--check"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_openapi_has_the_contract_routes():
    doc = json.loads((ROOT / "schemas" / "openapi.json").read_text())
    paths = doc["paths"]
    assert {"get"} <= set(paths["/api/health"])
    assert {"get", "post"} <= set(paths["/api/maps"])
    assert {"get", "delete"} <= set(paths["/api/maps/{map_id}"])
    assert {"get"} <= set(paths["/api/jobs/{job_id}"])
    assert {"get"} <= set(paths["/tiles/{map_id}/{rel}"])
    assert {"post"} <= set(paths["/api/maps/{map_id}/localize"])
    schemas = doc["components"]["schemas"]
    assert {"MapPublic", "MapsPublic", "MapCreated", "JobPublic", "ErrorBody", "Health", "Identity",
            "LocalizeRequest", "LocalizeResult"} <= set(schemas)


def _subcommands() -> dict[str, object]:
    p = parser()
    sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices  # type: ignore[attr-defined]


def test_cli_subcommands_of_the_contract():
    assert {"serve", "worker", "build", "demo-city", "keys", "bench"} <= set(_subcommands())


def test_keys_create_prints_a_working_key(tmp_path):
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    navtiles = Path(sys.executable).parent / "navtiles"
    out = subprocess.run([str(navtiles), "keys", "create", "--role", "operator", "--data-dir", str(tmp_path), "--json"],
                         capture_output=True, text=True, check=True)
    created = json.loads(out.stdout)
    assert created["role"] == "operator" and created["key"].startswith("nt_")
    bad = subprocess.run([str(navtiles), "keys", "create", "--role", "ingest", "--data-dir", str(tmp_path)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "sensor" in bad.stderr
    with TestClient(create_app(Settings(data_dir=tmp_path))) as c:
        r = c.get("/api/me", headers={"Authorization": f"Bearer {created['key']}"})
        assert r.status_code == 200 and r.json()["role"] == "operator"


def test_readme_names_the_two_commands_and_ci_calls_make_test():
    readme = (ROOT / "README.md").read_text()
    assert "make run" in readme and "make test" in readme
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci


def _imports_outside_try(tree) -> set[str]:
    """Top-level module names imported anywhere in ``tree`` except inside a ``try`` that catches ImportError."""
    import ast

    guarded: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                h.type is None or "ImportError" in ast.unparse(h.type) or "ModuleNotFoundError" in ast.unparse(h.type)
                for h in node.handlers):
            guarded.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    names = set()
    for node in ast.walk(tree):
        if id(node) in guarded:
            continue
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_every_module_the_installed_package_imports_is_a_base_dependency():
    """`pip install navtiles` alone runs every command: no import outside a try/except ImportError needs an
    extra (a command that died half-way with ModuleNotFoundError is how this was found)."""
    import ast
    import importlib.metadata as md
    import re
    import sys
    import tomllib

    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    base = {re.split(r"[<>=!~;\[ ]", d, maxsplit=1)[0].lower().replace("_", "-") for d in doc["project"]["dependencies"]}
    dists = md.packages_distributions()
    ours = {"server", "workers", "tiles", "schemas"}
    # needed only where a command checks for them first and names the extra (test_training_commands_...),
    # by the tests' validators, or where only what the module itself produced can need it (br content)
    beyond_base = {"sklearn": "train", "skl2onnx": "train", "onnx": "train", "jsonschema": "dev",
                   "referencing": "dev", "brotli": "br content exists only when brotli is installed",
                   # only in DaskExecutor's methods: its constructor refuses (dask_missing) without the extra
                   "dask": "dask", "distributed": "dask"}
    missing = {}
    for package in sorted(ours):
        for path in sorted((ROOT / package).rglob("*.py")):
            for name in _imports_outside_try(ast.parse(path.read_text(), str(path))):
                if name in ours or name in beyond_base or name in sys.stdlib_module_names or name == "__future__":
                    continue
                owners = {d.lower().replace("_", "-") for d in dists.get(name, [name])}
                if not owners & base:
                    missing.setdefault(name, []).append(str(path.relative_to(ROOT)))
    assert not missing, f"imported but not a base dependency (add it, or guard it and name the extra): {missing}"


def _release(version: str) -> tuple[int, ...]:
    """(major, minor, micro) of a version string ("0.58.0", "0.59.0rc1" -> (0, 59, 0))."""
    from itertools import takewhile

    return tuple(int("".join(takewhile(str.isdigit, part)) or 0) for part in version.split(".")[:3])


def test_uvicorn_is_a_release_the_fast_protocol_is_tested_with():
    """server/protocol.py subclasses uvicorn's httptools protocol and reads its internals: pyproject.toml pins
    uvicorn to the range it is tested with (UVICORN_RANGE), and the uvicorn installed is in it."""
    import importlib.metadata as md
    import tomllib

    from server.protocol import UVICORN_RANGE

    low, high = UVICORN_RANGE
    wanted = f"uvicorn>={low},<{high}"
    deps = [d.split(";")[0].replace(" ", "") for d in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]]
    pinned = [d for d in deps if d.startswith("uvicorn")]
    assert pinned == [wanted], f"pyproject.toml pins {pinned}, server/protocol.py is tested with {wanted} (UVICORN_RANGE)"
    installed = md.version("uvicorn")
    assert _release(low) <= _release(installed) < _release(high), (
        f"uvicorn {installed} is installed, but server/protocol.py (TileHttpProtocol subclasses uvicorn's internals) "
        f"is tested only with {wanted}: install one (pip install '{wanted}'), or run tests/test_tile_protocol.py "
        f"and tests/test_tile_serving.py on {installed} and widen UVICORN_RANGE and pyproject.toml")


def test_training_commands_name_their_extra_in_one_line_when_it_is_missing(monkeypatch, capsys):
    from server.cli import main

    monkeypatch.setitem(sys.modules, "skl2onnx", None)  # import raises ImportError
    try:
        main(["acoustic", "train", "/nonexistent", "--out", "/nonexistent-out"])
    except SystemExit as exc:
        message = str(exc.code)
    else:
        raise AssertionError("train ran without skl2onnx")
    assert message == ("navtiles acoustic train needs the train extra (skl2onnx is not installed): "
                       "pip install 'navtiles[train]'")
