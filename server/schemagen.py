"""Write the files generated from the pydantic models of schemas/: ``schemas/openapi.json`` (the app's
OpenAPI document) and ``web/src/core/types.ts`` (its TypeScript types, the named Literal aliases, and the
constants in :data:`CONSTANTS`).

    python -m server.schemagen          # rewrite them
    python -m server.schemagen --check  # exit 1 when a checked-in file differs (what the drift test runs)

It lives in server/ because the OpenAPI document is the app's: schemas/ stays a package of wire models.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pydantic import BaseModel

ROOT = Path(__file__).resolve().parent.parent
OPENAPI_PATH = ROOT / "schemas" / "openapi.json"
TYPES_PATH = ROOT / "web" / "src" / "core" / "types.ts"
REGENERATE = "make schemas   (or: .venv/bin/python -m server.schemagen)"
#: constants of schemas/ that the viewer uses too, written into types.ts as ``export const``
CONSTANTS: tuple[tuple[str, str], ...] = (
    ("schemas.cells", "LOD_LEVELS"),
    ("schemas.stream", "STREAM_LODS"),
    ("schemas.sensors", "BGEIGIE_CPM_PER_USV_H"),
)


def openapi_document() -> dict[str, Any]:
    from server.app import create_app
    from server.settings import Settings

    app = create_app(Settings(data_dir=Path("var"), workers=0))
    doc = app.openapi()
    doc["info"]["version"] = "1"  # the contract's version, not the package's: keeps the file stable across releases
    return doc


def openapi_text() -> str:
    return json.dumps(openapi_document(), indent=2, sort_keys=True) + "\n"


def _schema_modules() -> list[Any]:
    import importlib
    import pkgutil

    import schemas

    return [importlib.import_module(f"schemas.{info.name}") for info in pkgutil.iter_modules(schemas.__path__)]


def wire_models() -> dict[str, type[BaseModel]]:
    """The pydantic models of schemas/ by name (to write a subclass as ``interface X extends Base``)."""
    from pydantic import BaseModel

    found: dict[str, type[BaseModel]] = {}
    for module in _schema_modules():
        for name, value in vars(module).items():
            if isinstance(value, type) and issubclass(value, BaseModel) and value.__module__ == module.__name__:
                found[name] = value
    return found


def _model_base(cls: type[BaseModel] | None, models: dict[str, type[BaseModel]]) -> type[BaseModel] | None:
    """The wire model ``cls`` extends (not WireModel itself), if any."""
    from pydantic import BaseModel

    from schemas.common import WireModel

    if cls is None:
        return None
    bases = [b for b in cls.__bases__ if b is not WireModel and b in models.values() and issubclass(b, BaseModel)]
    return bases[0] if len(bases) == 1 else None


def named_literals() -> dict[str, tuple[str, ...]]:
    """The Literal aliases of schemas/ (Role, JobState, ...): TypeScript gets the same names."""
    import typing

    found: dict[str, tuple[str, ...]] = {}
    for module in _schema_modules():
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


def constants_text() -> list[str]:
    """``export const`` lines for :data:`CONSTANTS`: numbers, strings, and tuples of them (a tuple of a
    named Literal's values is typed as a readonly array of that alias)."""
    import importlib

    out = []
    for module, name in CONSTANTS:
        value = getattr(importlib.import_module(module), name)
        if isinstance(value, tuple):
            item = _LITERALS.get(frozenset(value)) or " | ".join(dict.fromkeys(
                "string" if isinstance(v, str) else "number" for v in value))
            values = ", ".join(json.dumps(v) for v in value)
            out.append(f"export const {name}: readonly {item}[] = Object.freeze([{values}]);")
        elif isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise TypeError(f"{module}.{name}: only numbers, strings and tuples of them are generated")
        else:
            out.append(f"export const {name} = {json.dumps(value)};")
    out.append("")
    return out


def _ts_object(schema: dict[str, Any], indent: str = "", only: set[str] | None = None) -> str:
    """A TypeScript object type of a JSON Schema object; ``only``: just these properties."""
    required = set(schema.get("required", []))
    lines = ["{"]
    for name, prop in schema.get("properties", {}).items():
        if only is not None and name not in only:
            continue
        doc = prop.get("description")
        if doc:
            lines.append(f"{indent}  /** {doc} */")
        optional = "" if name in required else "?"
        lines.append(f"{indent}  {name}{optional}: {_ts_type(prop)};")
    lines.append(f"{indent}}}")
    return "\n".join(lines)


def types_text(doc: dict[str, Any]) -> str:
    out = [
        "// Wire types of the navtiles HTTP API, written by `python -m server.schemagen` from schemas/.",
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
    out += constants_text()
    components = doc["components"]["schemas"]
    models = wire_models()
    written: set[str] = set()

    def interface(name: str, schema: dict[str, Any]) -> None:
        """``export interface``; a model that extends another wire model gets ``extends`` and its own
        fields only (the base is written too when no route names it)."""
        cls = models.get(name)
        base = _model_base(cls, models)
        only = None
        head = f"export interface {name}"
        if cls is not None and base is not None:
            if base.__name__ not in components and base.__name__ not in written:
                base_schema = base.model_json_schema(mode="serialization", ref_template="#/components/schemas/{model}")
                interface(base.__name__, base_schema)
            own = set(vars(cls).get("__annotations__", {}))
            only = {f for f in cls.model_fields if f not in base.model_fields or f in own}
            head += f" extends {base.__name__}"
        if schema.get("description"):
            out.append(f"/** {schema['description'].strip().splitlines()[0]} */")
        out.append(f"{head} {_ts_object(schema, only=only)}")
        out.append("")
        written.add(name)

    for name, schema in sorted(components.items()):
        if name in ("HTTPValidationError", "ValidationError") or name.startswith("Body_"):
            continue
        if schema.get("type") == "object" or "properties" in schema:
            interface(name, schema)
        else:
            if schema.get("description"):
                out.append(f"/** {schema['description'].strip().splitlines()[0]} */")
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
