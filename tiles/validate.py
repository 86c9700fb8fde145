"""Validation of 3D Tiles 1.1 tilesets and their glTF content.

:func:`validate_tileset` checks a tileset.json against the official JSON schemas and against
the rules of the specification that a schema cannot express (see docs/tiles.md for the list).
:func:`validate_glb` runs the Khronos glTF validator (npm ``gltf-validator``) through
``web/scripts/validate-gltf.mjs``.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Any, TypeGuard
from urllib.parse import unquote, urlparse

import numpy as np

from schemas.errors import NavtilesError
from tiles.glb import GLB_MAGIC, GLB_VERSION
from tiles.tolerance import tol

REPO_ROOT = Path(__file__).resolve().parent.parent
VALIDATE_GLTF_SCRIPT = REPO_ROOT / "web" / "scripts" / "validate-gltf.mjs"

KNOWN_VERSIONS = ("1.0", "1.1")


# --------------------------------------------------------------------------- JSON schema


@lru_cache(maxsize=4)
def _schema_validator(schema_dir: str):
    """Draft 2020-12 validator for tileset.schema.json with every schema under ``schema_dir``
    registered by absolute file URI, by path relative to schema_dir and by ``$id``."""
    from jsonschema import Draft202012Validator
    from referencing import Registry, Resource
    from referencing.jsonschema import DRAFT202012

    root = Path(schema_dir).resolve()
    entries: list[tuple[str, Resource]] = []
    for path in sorted(root.rglob("*.schema.json")):
        contents = json.loads(path.read_text(encoding="utf-8"))
        resource = Resource.from_contents(contents, default_specification=DRAFT202012)
        entries.append((path.as_uri(), resource))
        entries.append((path.relative_to(root).as_posix(), resource))
        if isinstance(contents.get("$id"), str):
            entries.append((contents["$id"], resource))
    if not entries:
        raise NavtilesError(f"no *.schema.json files under {root}", code="schema_missing")
    registry = Registry().with_resources(entries)
    entry = root / "tileset.schema.json"
    if not entry.is_file():
        raise NavtilesError(f"{entry} is missing: not a 3D Tiles schema folder", code="schema_missing")
    return Draft202012Validator({"$ref": entry.as_uri()}, registry=registry)


def schema_problems(doc: Any, schema_dir: Path) -> list[str]:
    """JSON-schema violations of a tileset document, one readable line each."""
    validator = _schema_validator(str(Path(schema_dir).resolve()))
    problems = []
    for error in sorted(validator.iter_errors(doc), key=lambda e: list(map(str, e.absolute_path))):
        where = "/".join(str(p) for p in error.absolute_path) or "(document)"
        problems.append(f"schema: {where}: {error.message}")
    return problems


# --------------------------------------------------------------------------- geometry


def _matrix(transform: list[float] | None) -> np.ndarray:
    """4x4 matrix of a 3D Tiles ``transform`` (16 numbers, column-major); identity for None."""
    if transform is None:
        return np.eye(4)
    return np.asarray(transform, dtype=np.float64).reshape(4, 4).T


def _box(numbers: list[float], m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), half-axes (3,3) as rows) of a ``box`` after the affine matrix ``m``."""
    b = np.asarray(numbers, dtype=np.float64)
    centre = m[:3, :3] @ b[:3] + m[:3, 3]
    axes = b[3:].reshape(3, 3) @ m[:3, :3].T
    return centre, axes


def _box_corners(centre: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(8,3) corners of an oriented box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    return centre + signs @ axes


def _tolerance(*arrays: np.ndarray) -> float:
    scale = max(float(np.abs(a).max()) for a in arrays)
    return tol.contain + tol.rel * scale  # absolute plus relative to the coordinates' size


def _points_in_box(points: np.ndarray, centre: np.ndarray, axes: np.ndarray) -> bool:
    """Whether all (K,3) points lie in the box (non-degenerate), with tolerance."""
    slack = _tolerance(points, centre, axes)
    # coordinates along each half-axis, in units of that half-axis; the tolerance in metres
    # becomes slack / |axis| in those units
    u = np.linalg.solve(axes.T, (points - centre).T).T
    lengths = np.linalg.norm(axes, axis=1)
    return bool(np.all(np.abs(u) <= 1.0 + slack / lengths))


def _sphere(numbers: list[float], m: np.ndarray) -> tuple[np.ndarray, float]:
    s = np.asarray(numbers, dtype=np.float64)
    centre = m[:3, :3] @ s[:3] + m[:3, 3]
    scale = float(np.linalg.svd(m[:3, :3], compute_uv=False).max())
    return centre, float(s[3]) * scale


def _volume_inside(inner: dict, m_inner: np.ndarray, outer: dict, m_outer: np.ndarray) -> bool | None:
    """Whether bounding volume ``inner`` lies inside ``outer`` (each in the frame its matrix maps
    to the root frame). None when the pair of kinds is not compared (region vs box/sphere)."""
    if "box" in outer and "box" in inner:
        oc, oa = _box(outer["box"], m_outer)
        ic, ia = _box(inner["box"], m_inner)
        return _points_in_box(_box_corners(ic, ia), oc, oa)
    if "box" in outer and "sphere" in inner:
        oc, oa = _box(outer["box"], m_outer)
        sc, r = _sphere(inner["sphere"], m_inner)
        # the sphere is inside iff its centre is inside the box shrunk by r along each face normal
        normals = np.linalg.inv(oa.T)  # row i: gradient of coordinate u_i
        u = normals @ (sc - oc)
        reach = r * np.linalg.norm(normals, axis=1)
        slack = _tolerance(oc, oa, sc) / np.linalg.norm(oa, axis=1)
        return bool(np.all(np.abs(u) + reach <= 1.0 + slack))
    if "sphere" in outer and "sphere" in inner:
        oc, orad = _sphere(outer["sphere"], m_outer)
        ic, irad = _sphere(inner["sphere"], m_inner)
        return float(np.linalg.norm(ic - oc)) + irad <= orad + _tolerance(oc, ic, np.array([orad]))
    if "sphere" in outer and "box" in inner:
        oc, orad = _sphere(outer["sphere"], m_outer)
        ic, ia = _box(inner["box"], m_inner)
        corners = _box_corners(ic, ia)
        return bool(np.all(np.linalg.norm(corners - oc, axis=1) <= orad + _tolerance(corners, oc)))
    if "region" in outer and "region" in inner:
        o = np.asarray(outer["region"], dtype=np.float64)
        inner_r = np.asarray(inner["region"], dtype=np.float64)
        lon_ok = _lon_range_inside(inner_r[0], inner_r[2], o[0], o[2], tol.zero)
        return bool(
            lon_ok
            and inner_r[1] >= o[1] - tol.zero
            and inner_r[3] <= o[3] + tol.zero
            and inner_r[4] >= o[4] - tol.contain
            and inner_r[5] <= o[5] + tol.contain
        )
    return None


def _lon_range_inside(w_in: float, e_in: float, w_out: float, e_out: float, slack: float) -> bool:
    """Longitude interval [w_in, e_in] within [w_out, e_out]; west > east crosses the antimeridian."""
    two_pi = 2.0 * math.pi

    def span(w: float, e: float) -> tuple[float, float]:
        return (w, e) if w <= e else (w, e + two_pi)

    a0, a1 = span(w_in, e_in)
    b0, b1 = span(w_out, e_out)
    for shift in (-two_pi, 0.0, two_pi):
        if a0 + shift >= b0 - slack and a1 + shift <= b1 + slack:
            return True
    return False


def _volume_problems(bv: dict, where: str) -> list[str]:
    """Degenerate or inconsistent bounding volumes."""
    problems = []
    if "box" in bv and len(bv["box"]) == 12:
        axes = np.asarray(bv["box"][3:], dtype=np.float64).reshape(3, 3)
        lengths = np.linalg.norm(axes, axis=1)
        if np.any(lengths < tol.length):
            problems.append(f"{where}: box has a zero-length half-axis {axes.tolist()}")
        else:
            unit = axes / lengths[:, None]
            if abs(float(np.linalg.det(unit))) < tol.rel:
                problems.append(f"{where}: box half-axes are linearly dependent {axes.tolist()}")
    if "region" in bv and len(bv["region"]) == 6:
        west, south, east, north, hmin, hmax = bv["region"]
        if not (-math.pi <= west <= math.pi and -math.pi <= east <= math.pi):
            problems.append(f"{where}: region longitudes must be within [-π, π]")
        if not (-math.pi / 2 <= south <= north <= math.pi / 2):
            problems.append(f"{where}: region needs -π/2 ≤ south ≤ north ≤ π/2")
        if hmin > hmax:
            problems.append(f"{where}: region minimum height {hmin} is above its maximum {hmax}")
    if "sphere" in bv and len(bv["sphere"]) == 4 and bv["sphere"][3] <= 0:
        problems.append(f"{where}: sphere radius must be positive")
    return problems


def _transform_problems(transform: list[float], where: str) -> list[str]:
    m = _matrix(transform)
    problems = []
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=tol.zero):
        problems.append(f"{where}: transform is not affine (last row {m[3].tolist()} must be [0, 0, 0, 1])")
    if abs(float(np.linalg.det(m[:3, :3]))) < tol.zero:
        problems.append(f"{where}: transform is singular")
    return problems


# --------------------------------------------------------------------------- content


def _glb_header_problem(path: Path) -> str | None:
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(12)
    if len(head) < 12:
        return f"{size} bytes is too short for a GLB"
    magic, version, length = struct.unpack("<III", head)
    if magic != GLB_MAGIC:
        return "does not start with the GLB magic 'glTF'"
    if version != GLB_VERSION:
        return f"GLB version {version}, expected 2"
    if length != size:
        return f"GLB header length {length} differs from the file size {size}"
    return None


def _content_problems(content: dict, base: Path, where: str) -> list[str]:
    uri = content.get("uri")
    if not isinstance(uri, str):
        return []
    parsed = urlparse(uri)
    if parsed.scheme and parsed.scheme != "file":
        return []  # remote (http, data, ...) content is not fetched
    path = Path(unquote(parsed.path))
    path = path if path.is_absolute() else base / path
    if not path.is_file():
        return [f"{where}: content {uri!r} does not exist at {path}"]
    if path.suffix.lower() == ".glb":
        problem = _glb_header_problem(path)
        if problem:
            return [f"{where}: content {uri!r}: {problem}"]
    return []


# --------------------------------------------------------------------------- semantics


def semantic_problems(doc: dict, base: Path) -> list[str]:
    """Rules of the 3D Tiles 1.1 specification beyond the schema (see docs/tiles.md)."""
    problems: list[str] = []
    asset = doc.get("asset")
    if isinstance(asset, dict) and "version" in asset and asset["version"] not in KNOWN_VERSIONS:
        problems.append(f"asset.version {asset.get('version')!r} is not a 3D Tiles version {KNOWN_VERSIONS}")
    used = doc.get("extensionsUsed", [])
    for name in doc.get("extensionsRequired", []):
        if name not in used:
            problems.append(f"extensionsRequired names {name!r}, which extensionsUsed lacks")
    root = doc.get("root")
    if not isinstance(root, dict):
        return problems
    if "refine" not in root:
        problems.append("root: refine must be given on the root tile (ADD or REPLACE)")
    top_error = doc.get("geometricError")
    if _is_number(top_error) and _is_number(root.get("geometricError")) and root["geometricError"] > top_error:
        problems.append(
            f"root: geometricError {root['geometricError']} exceeds the tileset's geometricError {top_error}"
        )

    # iterative walk: (tile, where, parent tile or None, the parent's matrix to the root frame)
    stack: list[tuple[dict, str, dict | None, np.ndarray]] = [(root, "root", None, np.eye(4))]
    while stack:
        tile, where, parent, parent_m = stack.pop()
        if not isinstance(tile, dict):
            continue
        m = parent_m
        if isinstance(tile.get("transform"), list) and len(tile["transform"]) == 16:
            problems += _transform_problems(tile["transform"], where)
            m = parent_m @ _matrix(tile["transform"])
        refine = tile.get("refine")
        if refine is not None and refine not in ("ADD", "REPLACE"):
            problems.append(f"{where}: refine {refine!r} is neither ADD nor REPLACE")
        bv = tile.get("boundingVolume")
        if not (isinstance(bv, dict) and _volume_shape_ok(bv)):
            bv = None
        if bv is not None:
            problems += _volume_problems(bv, where)
        if parent is not None:
            pe, ce = parent.get("geometricError"), tile.get("geometricError")
            if _is_number(pe) and _is_number(ce) and ce > pe:
                problems.append(f"{where}: geometricError {ce} is larger than its parent's {pe}")
            pbv = parent.get("boundingVolume")
            if bv is not None and isinstance(pbv, dict) and _volume_shape_ok(pbv) and _volume_sane(pbv) and _volume_sane(bv):
                inside = _volume_inside(bv, m, pbv, parent_m)
                if inside is False:
                    problems.append(f"{where}: boundingVolume is not inside its parent's boundingVolume")
        if "content" in tile and "contents" in tile:
            problems.append(f"{where}: a tile has either content or contents, not both")
        contents = [tile["content"]] if isinstance(tile.get("content"), dict) else []
        contents += [c for c in tile.get("contents", []) if isinstance(c, dict)]
        for i, content in enumerate(contents):
            cw = f"{where}/content" if "content" in tile else f"{where}/contents/{i}"
            cbv = content.get("boundingVolume")
            if isinstance(cbv, dict) and _volume_shape_ok(cbv):
                problems += _volume_problems(cbv, cw)
                if bv is not None and _volume_sane(cbv) and _volume_sane(bv) and _volume_inside(cbv, m, bv, m) is False:
                    problems.append(f"{cw}: content boundingVolume is not inside the tile's boundingVolume")
            problems += _content_problems(content, base, cw)
        for i, child in enumerate(tile.get("children", []) or []):
            stack.append((child, f"{where}/children/{i}", tile, m))
    return problems


def _is_number(v: Any) -> TypeGuard[int | float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _volume_shape_ok(bv: dict) -> bool:
    """The volume has a kind with the right count of finite numbers (else the schema reports it)."""
    for kind, size in (("box", 12), ("region", 6), ("sphere", 4)):
        if kind in bv:
            values = bv[kind]
            return isinstance(values, list) and len(values) == size and all(_is_number(v) for v in values)
    return False


def _volume_sane(bv: dict) -> bool:
    """Non-degenerate enough to test containment against."""
    return not _volume_problems(bv, "")


def validate_tileset(tileset_path: Path, schema_dir: Path) -> list[str]:
    """Problems of a tileset.json (empty list: valid): schema violations, then semantic rules.

    tileset_path: the tileset.json; content URIs resolve against its folder.
    schema_dir: folder of the 3D Tiles 1.1 JSON schemas (tileset.schema.json at its top).
    """
    tileset_path = Path(tileset_path)
    try:
        doc = json.loads(tileset_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return [f"{tileset_path} does not exist"]
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return [f"{tileset_path} is not valid JSON: {exc}"]
    problems = schema_problems(doc, Path(schema_dir))
    if isinstance(doc, dict):
        problems += semantic_problems(doc, tileset_path.parent)
    return problems


def validate_glb(paths: list[Path]) -> dict[Path, dict]:
    """Run the Khronos glTF validator on every file (one node process for all).

    Returns, per given path, ``{"errors": n, "warnings": n, "infos": n, "hints": n, "messages": [...]}``.
    Raises NavtilesError (code ``gltf_validator_unavailable``) when node or the script is missing.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        return {}
    node = shutil.which("node")
    if node is None or not VALIDATE_GLTF_SCRIPT.is_file():
        raise NavtilesError(
            "the glTF validator needs node and web/scripts/validate-gltf.mjs (run npm ci in web/)",
            code="gltf_validator_unavailable",
        )
    listing = "\n".join(str(p.resolve()) for p in paths) + "\n"
    # stdout goes to a file: node writes to a file synchronously, while output to a pipe beyond its
    # buffer (64 KB) may be cut short when the script exits
    with tempfile.TemporaryFile() as out:
        proc = subprocess.run(
            [node, str(VALIDATE_GLTF_SCRIPT)],
            input=listing.encode("utf-8"),
            stdout=out,
            stderr=subprocess.PIPE,
            cwd=str(REPO_ROOT / "web"),
            check=False,
        )
        out.seek(0)
        stdout = out.read().decode("utf-8")
    if proc.returncode not in (0, 1) or not stdout.strip():
        raise NavtilesError(
            f"the glTF validator failed (exit {proc.returncode}): {proc.stderr.decode(errors='replace').strip()[:2000]}",
            code="gltf_validator_unavailable",
        )
    files = json.loads(stdout)["files"]
    return {p: files[str(p.resolve())] for p in paths}
