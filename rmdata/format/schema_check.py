"""A fast yes/no check of a JSON value against one of rmdata's own JSON schemas, so that reading an episode back
validates every message without paying for a general validator on each.

``jsonschema``'s validator walks a schema generically for every message (about half of the time it takes to load an
episode went there). ``compile_schema`` turns a schema into nested closures once, for the small vocabulary rmdata's
channel schemas use: ``type`` (one name or a list), ``properties``, ``required``, ``additionalProperties``,
``items``, ``minItems``, ``maxItems``, ``enum``, plus the annotations ``$schema``, ``title`` and ``description``. A
schema using any other keyword is refused when it is compiled (at import), so that a schema that grows a keyword
cannot be checked by half.

The check may only err on the strict side: whatever it accepts, Draft 2020-12 accepts (type names as jsonschema
defines them: "integer" takes 3 and 3.0 but never a bool, "number" no bool; object keywords apply to objects only,
array keywords to arrays only; ``enum`` compares values of the same type). A value it rejects goes to ``jsonschema``
for the messages, which stays the authority on what is wrong (``foxglove_msgs.schema_errors``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Check = Callable[[Any], bool]
ANNOTATIONS = frozenset({"$schema", "title", "description"})
KEYWORDS = frozenset({"type", "properties", "required", "additionalProperties", "items", "minItems", "maxItems",
                      "enum"}) | ANNOTATIONS


def _is_integer(v: Any) -> bool:
    t = type(v)
    return t is int or (t is float and v.is_integer())


_TYPES: dict[str, Check] = {
    "object": lambda v: type(v) is dict,
    "array": lambda v: type(v) is list,
    "string": lambda v: type(v) is str,
    "integer": _is_integer,
    "number": lambda v: type(v) is int or type(v) is float,
    "boolean": lambda v: type(v) is bool,
    "null": lambda v: v is None,
}


def _type_check(spec: Any) -> Check:
    names = [spec] if isinstance(spec, str) else list(spec)
    unknown = [n for n in names if n not in _TYPES]
    if unknown:
        raise ValueError(f"unknown JSON schema type(s) {unknown}")
    checks = [_TYPES[n] for n in names]
    if len(checks) == 1:
        return checks[0]
    return lambda v: any(c(v) for c in checks)


def _object_check(schema: dict[str, Any]) -> Check | None:
    props = {k: compile_schema(s) for k, s in schema.get("properties", {}).items()}
    required = tuple(schema.get("required", ()))
    extra = compile_schema(schema["additionalProperties"]) if "additionalProperties" in schema else None
    if not props and not required and extra is None:
        return None

    def check(v: dict) -> bool:
        for k in required:
            if k not in v:
                return False
        for k, x in v.items():
            c = props.get(k, extra)
            if c is not None and not c(x):
                return False
        return True

    return check


def _array_check(schema: dict[str, Any]) -> Check | None:
    item = compile_schema(schema["items"]) if "items" in schema else None
    lo, hi = schema.get("minItems", 0), schema.get("maxItems")
    if item is None and lo == 0 and hi is None:
        return None

    def check(v: list) -> bool:
        if len(v) < lo or (hi is not None and len(v) > hi):
            return False
        return item is None or all(item(x) for x in v)

    return check


def _enum_check(values: list[Any]) -> Check:
    allowed = [(type(e), e) for e in values]
    return lambda v: any(type(v) is t and v == e for t, e in allowed)


def compile_schema(schema: dict[str, Any]) -> Check:
    """A predicate that is True only for values ``schema`` accepts (see the module docstring). Raises ValueError for
    a keyword or type name outside the supported vocabulary."""
    if not isinstance(schema, dict):
        raise ValueError(f"a JSON schema here is an object, not {schema!r}")
    unknown = sorted(set(schema) - KEYWORDS)
    if unknown:
        raise ValueError(f"JSON schema keyword(s) {unknown} are not supported by the fast check")
    typed = _type_check(schema["type"]) if "type" in schema else None
    enum = _enum_check(schema["enum"]) if "enum" in schema else None
    obj, arr = _object_check(schema), _array_check(schema)

    def check(v: Any) -> bool:
        if typed is not None and not typed(v):
            return False
        if enum is not None and not enum(v):
            return False
        if isinstance(v, dict):  # as jsonschema applies object and array keywords
            return obj is None or obj(v)
        if isinstance(v, list):
            return arr is None or arr(v)
        return True

    return check


__all__ = ["KEYWORDS", "compile_schema"]
