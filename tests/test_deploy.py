"""The deployment as docker-compose.yml describes it (no docker engine here: the file is parsed), and the
settings it sets against the ones the code reads."""

from __future__ import annotations

import json
import re
from importlib.metadata import entry_points

import yaml

from server.cli import parser
from server.settings import Settings
from tests.conftest import ROOT

COMPOSE = ROOT / "docker-compose.yml"
#: what the deployment needs set in each service (signed tile URLs on, the first admin key, Dask)
REQUIRED = {
    "api": {"NAVTILES_BOOTSTRAP_KEY", "NAVTILES_TILE_URL_SECRET", "NAVTILES_TILE_URL_BASE", "NAVTILES_DATABASE_URL"},
    "worker": {"NAVTILES_DASK_SCHEDULER", "NAVTILES_DATABASE_URL"},
    "tiles": {"NAVTILES_TILE_URL_SECRET"},
}


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _interpolated(value: str) -> str:
    """A compose value with ``${NAME:-default}`` as its default and ``${NAME:?message}`` as a sample."""
    value = re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", value)
    return re.sub(r"\$\{[A-Z_]+:\?[^}]*\}", "x" * 32, value)


def _subcommands() -> dict[str, object]:
    sub = next(a for a in parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices  # type: ignore[attr-defined]


def code_settings() -> set[str]:
    """Every NAVTILES_* variable the code reads: the Settings fields and the names read from os.environ."""
    names = {f"NAVTILES_{name.upper()}" for name in Settings.model_fields}
    for pkg in ("server", "workers", "tiles"):
        for path in (ROOT / pkg).rglob("*.py"):
            names |= set(re.findall(r'"(NAVTILES_[A-Z_]+)"', path.read_text()))
    return names


def test_every_service_names_a_real_command():
    services = _compose()["services"]
    assert {"api", "worker", "dask-scheduler", "dask-worker", "tiles"} <= set(services)
    choices = _subcommands()
    dask = {e.name for e in entry_points(group="dask_cli")}
    for name, svc in services.items():
        image = svc.get("image", "")
        if image.startswith("navtiles:"):
            cmd = [_interpolated(c) for c in svc["command"]]
            if cmd[0] == "navtiles":
                assert cmd[1] in choices, (name, cmd)
                parser().parse_args(cmd[1:])  # every flag exists, every value parses
            else:
                assert cmd[0] == "dask" and cmd[1] in dask, (name, cmd)  # distributed's `dask scheduler|worker`
        elif name == "tiles":
            assert image.startswith("nginx:"), image
        else:
            assert name == "postgres" and image.startswith("postgres:"), (name, image)
    assert services["api"]["build"] == "." and (ROOT / "Dockerfile").is_file()
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "navtiles serve" in " ".join(json.loads(
        next(line for line in dockerfile.splitlines() if line.startswith("CMD"))[4:]))
    assert "'.[dask,postgres]'" in dockerfile  # the image runs the Dask scheduler and workers, and speaks PostgreSQL
    api = [_interpolated(c) for c in services["api"]["command"]]
    args = parser().parse_args(api[1:])
    assert args.processes >= 2 and args.workers == 0  # N API processes; jobs to the worker service
    scheduler = services["worker"]["environment"]["NAVTILES_DASK_SCHEDULER"]
    assert scheduler in services["dask-worker"]["command"] and scheduler.endswith(
        ":" + services["dask-scheduler"]["command"][services["dask-scheduler"]["command"].index("--port") + 1])


def test_the_settings_compose_sets_are_the_ones_the_code_reads():
    services = _compose()["services"]
    known = code_settings()
    assert {"NAVTILES_TILE_URL_SECRET", "NAVTILES_TILE_URL_BASE", "NAVTILES_DASK_SCHEDULER"} <= known
    for name, svc in services.items():
        env = svc.get("environment", {})
        assert isinstance(env, dict), name
        ours = {k for k in env if k.startswith("NAVTILES_")}
        assert ours <= known, (name, ours - known)
        assert REQUIRED.get(name, set()) <= ours, (name, REQUIRED[name] - ours)
    # the Dask workers run with the environment navtiles recommends for them
    from workers.executor import DASK_WORKER_ENV

    assert DASK_WORKER_ENV.items() <= services["dask-worker"]["environment"].items()
    # the API signs with the secret nginx checks with; both must be given (no default)
    api, tiles = services["api"]["environment"], services["tiles"]["environment"]
    assert api["NAVTILES_TILE_URL_SECRET"] == tiles["NAVTILES_TILE_URL_SECRET"]
    assert api["NAVTILES_TILE_URL_SECRET"].startswith("${NAVTILES_TILE_URL_SECRET:?")
    # what compose sets parses as the settings (the sample secret included)
    Settings(**{k.removeprefix("NAVTILES_").lower(): _interpolated(v) for k, v in api.items()})
    # api and worker share one PostgreSQL database: the postgres service's, started (healthy) before them
    pg = services["postgres"]
    assert "profiles" not in pg and pg["healthcheck"]["test"][1] == "pg_isready"
    url = _interpolated(api["NAVTILES_DATABASE_URL"])
    assert url == _interpolated(services["worker"]["environment"]["NAVTILES_DATABASE_URL"])
    env = pg["environment"]
    assert url == (f"postgresql://{env['POSTGRES_USER']}:{_interpolated(env['POSTGRES_PASSWORD'])}@postgres:5432/"
                   f"{env['POSTGRES_DB']}")
    assert services["api"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert Settings(database_url=url).database_url == url


def test_compose_nginx_serves_the_tiles_from_the_volume():
    """The nginx service reads the data volume (read-only) with deploy/nginx.conf as a template (the image's
    envsubst writes the secret in), which serves the cell GLBs with a key and every tile file with a token
    from the layout the content stage writes and sends everything else to the API."""
    services = _compose()["services"]
    tiles = services["tiles"]
    assert tiles["image"].startswith("nginx:") and tiles["depends_on"]["api"]["condition"] == "service_healthy"
    assert tiles["environment"]["NGINX_ENVSUBST_FILTER"] == "^NAVTILES_"
    volumes = tiles["volumes"]
    assert "navtiles-data:/data:ro" in volumes
    for svc in ("api", "worker"):
        assert "navtiles-data:/data" in services[svc]["volumes"]
    conf_mount = next(v for v in volumes if v.endswith(":/etc/nginx/templates/default.conf.template:ro"))
    conf = (ROOT / conf_mount.split(":")[0]).read_text()
    assert "server api:8000;" in conf and "auth_request /_navtiles_auth;" in conf and "gzip_static always;" in conf
    assert "gunzip on;" in conf and 'add_header Cache-Control "private, max-age=0, must-revalidate"' in conf
    # through the map's current version (server/updates.py swaps the link `current` at a switch)
    assert conf.count("if (-d /data/maps/$tile_map/current) { set $tile_root /data/maps/$tile_map/current; }") == 3
    assert "alias $tile_root/navtiles/cells/$tile_rel;" in conf
    assert "alias $tile_root/tiles/$tile_rel;" in conf
    assert conf.count("if ($arg_since) { return 418; }") == 2
    # the only ${...} the template has is the secret: envsubst leaves nginx's own variables alone
    assert set(re.findall(r"\$\{([A-Za-z_]+)\}", conf)) == {"NAVTILES_TILE_URL_SECRET"}
    assert conf.count('secure_link_md5 "$secure_link_expires$tile_prefix ${NAVTILES_TILE_URL_SECRET}";') == 2
    location = re.search(r'location ~ "(\^/tiles/[^"]+)"', conf).group(1)
    pattern = re.compile(location.replace("(?<", "(?P<"))
    for url in ("/tiles/map_0123456789abcdef/cells/12.glb", "/tiles/map_0123456789abcdef/cells/3/to/41.glb",
                "/tiles/map_0123456789abcdef/cells/3/upgrade/41.glb"):
        assert pattern.match(url), url
    for url in ("/tiles/map_0123456789abcdef/tileset.json", "/tiles/map_0123456789abcdef/cells/3/to/x.glb",
                "/tiles/map_0123456789abcdef/cells/3/missing", "/tiles/map_0123456789abcdef/cells/3/from/4.glb",
                "/tiles/../cells/1.glb"):
        assert not pattern.match(url), url
    assert pattern.match("/tiles/map_0123456789abcdef/cells/3/to/41.glb").group("tile_rel") == "3/to/41.glb"
    assert pattern.match("/tiles/map_0123456789abcdef/cells/3/upgrade/41.glb").group("tile_rel") == "3/upgrade/41.glb"
    from tiles.layout import CONTENT_CELLS, CONTENT_DIR, TILES_DIR

    assert (CONTENT_DIR, CONTENT_CELLS, TILES_DIR) == ("navtiles", "cells", "tiles")
