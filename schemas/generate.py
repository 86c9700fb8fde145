"""Write the files generated from the pydantic models: ``schemas/openapi.json`` and ``web/src/core/types.ts``.

    python -m schemas.generate          # rewrite them
    python -m schemas.generate --check  # exit 1 when a checked-in file differs (what the drift test runs)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
OPENAPI_PATH = ROOT / "schemas" / "openapi.json"
TYPES_PATH = ROOT / "web" / "src" / "core" / "types.ts"
REGENERATE = "make schemas   (or: .venv/bin/python -m schemas.generate)"


def openapi_document() -> dict[str, Any]:
    from server.app import create_app
    from server.settings import Settings

    app = create_app(Settings(data_dir=Path("var"), workers=0))
    doc = app.openapi()
    doc["info"]["version"] = "1"  # the contract's version, not the package's: keeps the file stable across releases
    return doc


def openapi_text() -> str:
    return json.dumps(openapi_document(), indent=2, sort_keys=True) + "\n"


def named_literals() -> dict[str, tuple[str, ...]]:
    """The Literal aliases of schemas/ (Role, JobState, ...): TypeScript gets the same names."""
    import importlib
    import pkgutil
    import typing

    import schemas

    found: dict[str, tuple[str, ...]] = {}
    for info in pkgutil.iter_modules(schemas.__path__):
        module = importlib.import_module(f"schemas.{info.name}")
        for name, value in vars(module).items():
            if typing.get_origin(value) is typing.Literal and name[0].isupper():
                found[name] = typing.get_args(value)
    return dict(sorted(found.items()))


_LITERALS: dict[frozenset, str] = {}


def _ts_type(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        return schema["$ref"].rsplit("/", 1)[-1]
    if "const" in schema:
        return _LITERALS.get(frozenset([schema["const"]]), json.dumps(schema["const"]))
    if "enum" in schema:
        return _LITERALS.get(frozenset(schema["enum"]), " | ".join(json.dumps(v) for v in schema["enum"]))
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return " | ".join(dict.fromkeys(_ts_type(s) for s in schema[key]))
    t = schema.get("type")
    if t == "array":
        inner = _ts_type(schema.get("items", {}))
        if inner == "number" and schema.get("minItems") == schema.get("maxItems") == 3:
            return "Vec3"
        return f"({inner})[]" if "|" in inner else f"{inner}[]"
    if t == "object":
        if "properties" in schema:
            return _ts_object(schema)
        extra = schema.get("additionalProperties")
        return f"Record<string, {_ts_type(extra) if isinstance(extra, dict) else 'unknown'}>"
    return {"string": "string", "integer": "number", "number": "number", "boolean": "boolean",
            "null": "null"}.get(t or "", "unknown")


def _ts_object(schema: dict[str, Any], indent: str = "") -> str:
    required = set(schema.get("required", []))
    lines = ["{"]
    for name, prop in schema.get("properties", {}).items():
        doc = prop.get("description")
        if doc:
            lines.append(f"{indent}  /** {doc} */")
        optional = "" if name in required else "?"
        lines.append(f"{indent}  {name}{optional}: {_ts_type(prop)};")
    lines.append(f"{indent}}}")
    return "\n".join(lines)


def types_text(doc: dict[str, Any]) -> str:
    out = [
        "// Wire types of the navtiles HTTP API, written by `python -m schemas.generate` from schemas/.",
        "// Do not edit: change the pydantic models and run `make schemas`.",
        "// Lengths are metres, times seconds, sizes bytes.",
        "",
        "/** [x, y, z] in metres */",
        "export type Vec3 = [number, number, number];",
        "",
    ]
    literals = named_literals()
    _LITERALS.clear()
    _LITERALS.update({frozenset(v): k for k, v in literals.items()})
    for name, values in literals.items():
        out.append(f"export type {name} = {' | '.join(json.dumps(v) for v in values)};")
    out.append("")
    for name, schema in sorted(doc["components"]["schemas"].items()):
        if name in ("HTTPValidationError", "ValidationError") or name.startswith("Body_"):
            continue
        if schema.get("description"):
            out.append(f"/** {schema['description'].strip().splitlines()[0]} */")
        if schema.get("type") == "object" or "properties" in schema:
            out.append(f"export interface {name} {_ts_object(schema)}")
        else:
            out.append(f"export type {name} = {_ts_type(schema)};")
        out.append("")
    return "\n".join(out)


def outputs() -> dict[Path, str]:
    doc = openapi_document()
    return {OPENAPI_PATH: json.dumps(doc, indent=2, sort_keys=True) + "\n", TYPES_PATH: types_text(doc)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    stale = []
    for path, text in outputs().items():
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current != text:
            stale.append(path)
            if not args.check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text, encoding="utf-8")
    if args.check and stale:
        names = ", ".join(str(p.relative_to(ROOT)) for p in stale)
        sys.stderr.write(f"out of date: {names}; regenerate with: {REGENERATE}\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
