"""JSON-schema validation of model output.

Uses ``jsonschema`` when it is installed; otherwise a small validator covering what LAQA's
schemas use (and what pydantic's ``model_json_schema`` emits): ``type`` (one or a list),
``enum``, ``const``, ``properties``, ``required``, ``additionalProperties``, ``items``,
``min/maxItems``, ``min/maxLength``, ``pattern``, ``minimum`` / ``maximum`` (and exclusive forms),
``anyOf`` / ``oneOf`` / ``allOf`` and local ``$ref`` into ``$defs`` / ``definitions``.
Unknown keywords are ignored, as the JSON-schema spec asks.
"""

from __future__ import annotations

import math
import re
from typing import Any


class SchemaValidationError(ValueError):
    """The instance does not match the schema; the message gives the JSON path."""


_TYPES: dict[str, Any] = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "integer": lambda v: (
        isinstance(v, int)
        and not isinstance(v, bool)
        or isinstance(v, float)
        and math.isfinite(v)
        and v.is_integer()
    ),
}


def validate(instance: Any, schema: dict[str, Any]) -> None:
    """Raise ``SchemaValidationError`` unless ``instance`` satisfies ``schema``."""
    try:
        import jsonschema  # type: ignore[import-untyped]
    except ImportError:
        _check(instance, schema, schema, "$")
        return
    try:
        jsonschema.validate(instance, schema)
    except jsonschema.ValidationError as exc:
        path = "$" + "".join(f"[{p!r}]" for p in exc.absolute_path)
        raise SchemaValidationError(f"{path}: {exc.message}") from exc


def is_valid(instance: Any, schema: dict[str, Any]) -> bool:
    try:
        validate(instance, schema)
    except SchemaValidationError:
        return False
    return True


def _resolve(ref: str, root: dict[str, Any]) -> dict[str, Any]:
    if not ref.startswith("#/"):
        raise SchemaValidationError(f"only local $ref is supported, got {ref!r}")
    node: Any = root
    for part in ref[2:].split("/"):
        node = node[part.replace("~1", "/").replace("~0", "~")]
    return node


def _check(v: Any, schema: dict[str, Any] | bool, root: dict[str, Any], path: str) -> None:
    if schema is True or schema == {}:
        return
    if schema is False:
        raise SchemaValidationError(f"{path}: no value is allowed here")
    assert isinstance(schema, dict)
    if "$ref" in schema:
        _check(v, _resolve(schema["$ref"], root), root, path)
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        if not any(_TYPES.get(t, lambda _: True)(v) for t in names):
            raise SchemaValidationError(f"{path}: expected {' or '.join(names)}, got {_kind(v)}")
    if "enum" in schema and v not in schema["enum"]:
        raise SchemaValidationError(f"{path}: {v!r} is not one of {schema['enum']!r}")
    if "const" in schema and v != schema["const"]:
        raise SchemaValidationError(f"{path}: expected {schema['const']!r}, got {v!r}")
    for key in ("allOf",):
        for sub in schema.get(key, []):
            _check(v, sub, root, path)
    if "anyOf" in schema:
        errors = _branch_errors(v, schema["anyOf"], root, path)
        if len(errors) == len(schema["anyOf"]):
            raise SchemaValidationError(f"{path}: matches no anyOf branch ({errors[0]})")
    if "oneOf" in schema:
        errors = _branch_errors(v, schema["oneOf"], root, path)
        if len(schema["oneOf"]) - len(errors) != 1:
            raise SchemaValidationError(f"{path}: must match exactly one oneOf branch")
    if isinstance(v, dict):
        _check_object(v, schema, root, path)
    elif isinstance(v, list):
        _check_array(v, schema, root, path)
    elif isinstance(v, str):
        if "minLength" in schema and len(v) < schema["minLength"]:
            raise SchemaValidationError(f"{path}: shorter than {schema['minLength']} characters")
        if "maxLength" in schema and len(v) > schema["maxLength"]:
            raise SchemaValidationError(f"{path}: longer than {schema['maxLength']} characters")
        if "pattern" in schema and not re.search(schema["pattern"], v):
            raise SchemaValidationError(f"{path}: does not match {schema['pattern']!r}")
    elif _TYPES["number"](v):
        _check_number(v, schema, path)


def _branch_errors(v: Any, branches: list[Any], root: dict[str, Any], path: str) -> list[str]:
    errors = []
    for sub in branches:
        try:
            _check(v, sub, root, path)
        except SchemaValidationError as exc:
            errors.append(str(exc))
    return errors


def _check_object(
    v: dict[str, Any], schema: dict[str, Any], root: dict[str, Any], path: str
) -> None:
    for name in schema.get("required", []):
        if name not in v:
            raise SchemaValidationError(f"{path}: missing required property {name!r}")
    props = schema.get("properties", {})
    extra = schema.get("additionalProperties", True)
    for key, value in v.items():
        if key in props:
            _check(value, props[key], root, f"{path}.{key}")
        elif extra is False:
            raise SchemaValidationError(f"{path}: unexpected property {key!r}")
        elif isinstance(extra, dict):
            _check(value, extra, root, f"{path}.{key}")


def _check_array(v: list[Any], schema: dict[str, Any], root: dict[str, Any], path: str) -> None:
    if "minItems" in schema and len(v) < schema["minItems"]:
        raise SchemaValidationError(f"{path}: fewer than {schema['minItems']} items")
    if "maxItems" in schema and len(v) > schema["maxItems"]:
        raise SchemaValidationError(f"{path}: more than {schema['maxItems']} items")
    items = schema.get("items")
    if isinstance(items, dict | bool):
        for i, item in enumerate(v):
            _check(item, items, root, f"{path}[{i}]")


def _check_number(v: float, schema: dict[str, Any], path: str) -> None:
    if isinstance(v, float) and not math.isfinite(v):
        raise SchemaValidationError(f"{path}: must be finite")
    if "minimum" in schema and v < schema["minimum"]:
        raise SchemaValidationError(f"{path}: {v} < minimum {schema['minimum']}")
    if "maximum" in schema and v > schema["maximum"]:
        raise SchemaValidationError(f"{path}: {v} > maximum {schema['maximum']}")
    if "exclusiveMinimum" in schema and v <= schema["exclusiveMinimum"]:
        raise SchemaValidationError(f"{path}: {v} <= exclusiveMinimum {schema['exclusiveMinimum']}")
    if "exclusiveMaximum" in schema and v >= schema["exclusiveMaximum"]:
        raise SchemaValidationError(f"{path}: {v} >= exclusiveMaximum {schema['exclusiveMaximum']}")


def _kind(v: Any) -> str:
    for name in ("null", "boolean", "integer", "number", "string", "array", "object"):
        if _TYPES[name](v):
            return name
    return type(v).__name__
