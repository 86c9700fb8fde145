"""deploy/nginx.conf run outside its container: the file templated onto loopback ports and local directories.

Shared by bench/signed_tiles.py and tests/test_signed_tiles.py (``make bench`` skips files starting with ``_``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEPLOY_CONF = ROOT / "deploy" / "nginx.conf"


def nginx_binary() -> str | None:
    """Debian's nginx (``make system`` installs it), or None."""
    return shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").is_file() else None)


def deploy_conf(tmp: Path, *, port: int, api_port: int, maps: Path, secret: str, workers: int = 1,
                access_log: bool = True) -> str:
    """A whole nginx.conf around deploy/nginx.conf as the deployment's nginx runs it: the secret written in
    (as the nginx image's envsubst does), listening on 127.0.0.1:``port``, the API on ``api_port``, the
    maps under ``maps`` and nginx's caches and temporary files under ``tmp``. Every anchor it replaces must
    be there (AssertionError otherwise)."""
    conf = DEPLOY_CONF.read_text()
    for old, new in (("${NAVTILES_TILE_URL_SECRET}", secret), ("listen 80;", f"listen 127.0.0.1:{port};"),
                     ("server api:8000;", f"server 127.0.0.1:{api_port};"), ("/data/maps/", f"{maps}/"),
                     ("/var/cache/nginx/", f"{tmp}/cache/")):
        assert old in conf, f"deploy/nginx.conf has no {old!r}"
        conf = conf.replace(old, new)
    assert "${" not in conf and " /data/" not in conf
    (tmp / "cache").mkdir(parents=True, exist_ok=True)
    # started by root, nginx's workers would run as nobody, who cannot read the (0700) temporary folders
    user = "user root root;\n" if os.geteuid() == 0 else ""
    log = f"access_log {tmp}/access.log;" if access_log else "access_log off;"
    return (f"{user}worker_processes {workers};\npid {tmp}/nginx.pid;\nerror_log {tmp}/error.log;\n"
            f"events {{ worker_connections 1024; }}\nhttp {{\n    {log}\n"
            f"    client_body_temp_path {tmp}/body; proxy_temp_path {tmp}/proxy; fastcgi_temp_path {tmp}/fastcgi;\n"
            f"    uwsgi_temp_path {tmp}/uwsgi; scgi_temp_path {tmp}/scgi;\n"
            f"    sendfile on; tcp_nopush on; keepalive_requests 1000000;\n{conf}\n}}\n")


def start_nginx(nginx: str, tmp: Path, conf_text: str) -> subprocess.Popen:
    """nginx in the foreground on ``conf_text`` (checked with ``nginx -t`` first: RuntimeError with its
    message when it is refused)."""
    conf = tmp / "nginx.conf"
    conf.write_text(conf_text)
    test = subprocess.run([nginx, "-t", "-p", str(tmp), "-c", str(conf)], capture_output=True, text=True)
    if test.returncode != 0:
        raise RuntimeError(f"nginx -t refused the configuration: {test.stderr.strip()}")
    return subprocess.Popen([nginx, "-p", str(tmp), "-c", str(conf), "-g", "daemon off;"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
