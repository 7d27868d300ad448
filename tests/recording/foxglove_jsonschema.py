"""Foxglove's JSON-schema handling, ported to Python to check our schemas the way it does.

Ported from foxglove/studio ``packages/mcap-support/src/parseChannel.ts`` (the ``json``
branch) and ``packages/mcap-support/src/parseJsonSchema.ts`` (commit 9abf66535509), which
Foxglove runs on every ``json`` channel of an MCAP file or a WebSocket advertisement: an
exception there makes the topic unusable. Lichtblick's copy
(lichtblick-suite/lichtblick, same paths, commit 3845f41691c1) is identical except that it
maps ``"integer"`` to ``float64`` instead of ``uint32`` (``integer=`` below).

Ported faithfully: the checks and their error texts, the datatypes produced (``name ->
[field definitions]``, nested objects named ``<parent>.<field>``). Not ported: the
``postprocessValue`` closures (base64 decoding of ``contentEncoding: base64`` strings),
which never reject a schema. JavaScript behaviour made explicit where Python differs:
``Object.entries(undefined)`` and reading a property of ``undefined`` throw ``TypeError``
(here :class:`FoxgloveSchemaError` with the JS message), ``JSON.stringify(undefined)`` is
``undefined``.

:func:`check_message` and :func:`resolve_path` are not ports: they check a decoded message
against the datatypes (each field declared, of its declared type, no null) and resolve a
message path (``/topic.a.b``) as Foxglove's panels would look it up.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

Field = dict[str, Any]
Datatypes = dict[str, list[Field]]


class FoxgloveSchemaError(Exception):
    """What Foxglove would throw for this channel (the JS error message)."""


def _js(v: object) -> str:
    """``JSON.stringify(v)`` as a template literal shows it."""
    return "undefined" if v is _UNDEFINED else json.dumps(v, separators=(",", ":"))


_UNDEFINED = object()


def _get(o: object, key: str) -> object:
    """``o[key]`` in JS: undefined for a missing key; TypeError on undefined/null."""
    if o is _UNDEFINED or o is None:
        raise FoxgloveSchemaError(
            f"TypeError: Cannot read properties of {'undefined' if o is _UNDEFINED else 'null'} "
            f"(reading '{key}')"
        )
    if isinstance(o, Mapping):
        return o.get(key, _UNDEFINED)
    return _UNDEFINED  # a property of a number/string/bool/array that JSON schemas do not have


def parse_json_schema(root: object, root_type_name: str, *, integer: str = "uint32") -> Datatypes:
    """``parseJsonSchema(rootJsonSchema, rootTypeName).datatypes``."""
    datatypes: Datatypes = {}

    def add_fields_recursive(schema: object, type_name: str, key_path: list[str]) -> None:
        fields: list[Field] = []
        stype = _get(schema, "type")
        if stype != "object":
            raise FoxgloveSchemaError(
                f'Expected "type": "object" for schema {type_name}, got {_js(stype)}'
            )
        props = _get(schema, "properties")
        if props is _UNDEFINED or props is None:
            raise FoxgloveSchemaError("TypeError: Cannot convert undefined or null to object")
        if not isinstance(props, Mapping):
            # Object.entries of a string/number/array yields its characters/indices, whose
            # "schemas" have no type: the loop below would throw "Unsupported type undefined"
            raise FoxgloveSchemaError(f"Unsupported type undefined for {'.'.join(key_path) or type_name}")
        for field_name, field_schema in props.items():
            path = ".".join([*key_path, field_name])
            one_of = _get(field_schema, "oneOf")
            if isinstance(one_of, list):
                if all(
                    isinstance(_get(alt, "const"), (int, float)) and not isinstance(_get(alt, "const"), bool)
                    for alt in one_of
                ):
                    for alt in one_of:
                        title = _get(alt, "title")
                        fields.append({"name": None if title is _UNDEFINED else title, "type": "uint32",
                                       "isConstant": True, "value": _get(alt, "const")})
                    fields.append({"name": field_name, "type": "uint32"})
                    continue
                raise FoxgloveSchemaError(
                    f"Unsupported type for {path}: oneOf alternatives must have number values"
                )
            ftype = _get(field_schema, "type")
            if ftype == "boolean":
                fields.append({"name": field_name, "type": "bool"})
            elif ftype == "string":
                enc = _get(field_schema, "contentEncoding")
                if enc is _UNDEFINED:
                    fields.append({"name": field_name, "type": "string"})
                elif enc == "base64":
                    fields.append({"name": field_name, "type": "uint8", "isArray": True})
                else:
                    raise FoxgloveSchemaError(f"Unsupported contentEncoding {_js(enc)} in {path}")
            elif ftype == "number":
                fields.append({"name": field_name, "type": "float64"})
            elif ftype == "integer":
                fields.append({"name": field_name, "type": integer})
            elif ftype == "object":
                nested = f"{type_name}.{field_name}"
                add_fields_recursive(field_schema, nested, [*key_path, field_name])
                fields.append({"name": field_name, "type": nested, "isComplex": True})
            elif ftype == "array":
                item_schema = _get(field_schema, "items")
                itype = _get(item_schema, "type")
                if itype == "boolean":
                    fields.append({"name": field_name, "type": "bool", "isArray": True})
                elif itype == "string":
                    enc = _get(item_schema, "contentEncoding")
                    if enc is not _UNDEFINED and enc is not None:
                        raise FoxgloveSchemaError(
                            f"Unsupported contentEncoding {_js(enc)} for array item {path}"
                        )
                    fields.append({"name": field_name, "type": "string", "isArray": True})
                elif itype == "number":
                    fields.append({"name": field_name, "type": "float64", "isArray": True})
                elif itype == "integer":
                    fields.append({"name": field_name, "type": integer, "isArray": True})
                elif itype == "object":
                    nested = f"{type_name}.{field_name}"
                    add_fields_recursive(item_schema, nested, [*key_path, field_name])
                    fields.append({"name": field_name, "type": nested, "isComplex": True, "isArray": True})
                else:
                    raise FoxgloveSchemaError(f"Unsupported type {_js(itype)} for array item {path}")
            else:  # case "null" and default
                raise FoxgloveSchemaError(f"Unsupported type {_js(ftype)} for {path}")
        datatypes[type_name] = fields

    add_fields_recursive(root, root_type_name, [])
    return datatypes


def parse_channel(
    message_encoding: str, schema_name: str, schema_encoding: str | None, schema_data: bytes,
    *, integer: str = "uint32",
) -> tuple[str, Datatypes]:
    """The ``json`` branch of ``parseChannel``: ``(fullSchemaName, datatypes)``."""
    if message_encoding != "json":
        raise ValueError("only the json branch of parseChannel is ported")
    if schema_encoding != "jsonschema":
        what = "no encoding" if schema_encoding is None else f"schema encoding '{schema_encoding}'"
        raise FoxgloveSchemaError(
            f"Message encoding {message_encoding} with {what} is not supported (expected jsonschema)"
        )
    datatypes: Datatypes = {}
    if len(schema_data) > 0:
        try:
            schema = json.loads(schema_data.decode())
        except ValueError as e:  # JSON.parse throws SyntaxError
            raise FoxgloveSchemaError(f"SyntaxError: {e}") from e
        if schema is None:  # `schema != undefined` is false for null: schemaless
            return schema_name, datatypes
        if not isinstance(schema, (dict, list)):  # typeof schema !== "object"
            raise FoxgloveSchemaError(f"Invalid schema, expected JSON object, got {type(schema).__name__}")
        datatypes = parse_json_schema(schema, schema_name, integer=integer)
    return schema_name, datatypes


# ------------------------------------------------------------------------------------------
# not ports: data against the datatypes
# ------------------------------------------------------------------------------------------

_UINT32_END = 2**32


def check_message(datatypes: Datatypes, type_name: str, msg: object, where: str = "") -> list[str]:
    """Violations of ``msg`` against ``datatypes[type_name]``: a field absent from the
    schema (a message path Foxglove would not know), a value of another type than declared
    (``uint32`` must be an int in [0, 2**32)), a null."""
    out: list[str] = []
    if not isinstance(msg, dict):
        return [f"{where or type_name}: expected an object, got {msg!r}"]
    fields = {f["name"]: f for f in datatypes[type_name] if not f.get("isConstant")}
    for k, v in msg.items():
        p = f"{where}.{k}" if where else k
        f = fields.get(k)
        if f is None:
            out.append(f"{p}: not in the schema")
            continue
        if f.get("isArray"):
            if not isinstance(v, list):
                out.append(f"{p}: expected an array, got {v!r}")
                continue
            for i, x in enumerate(v):
                out += _check_value(datatypes, f, x, f"{p}[{i}]")
        else:
            out += _check_value(datatypes, f, v, p)
    return out


def _check_value(datatypes: Datatypes, f: Field, v: object, p: str) -> list[str]:
    t = f["type"]
    if v is None:
        return [f"{p}: null (declared {t})"]
    if f.get("isComplex"):
        return check_message(datatypes, t, v, p)
    ok = {
        "bool": lambda x: isinstance(x, bool),
        "string": lambda x: isinstance(x, str),
        "float64": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
        "uint32": lambda x: isinstance(x, int) and not isinstance(x, bool) and 0 <= x < _UINT32_END,
        "uint8": lambda x: isinstance(x, str),  # base64 text before post-processing
    }[t](v)
    return [] if ok else [f"{p}: {v!r} is not a {t}"]


def resolve_path(datatypes: Datatypes, root: str, fields: list[str]) -> Field:
    """The field definition a message path ``/topic.a.b`` (``fields = ["a", "b"]``) names."""
    type_name = root
    f: Field = {"type": root, "isComplex": True}
    for name in fields:
        if not f.get("isComplex"):
            raise KeyError(f"{'.'.join(fields)}: {f['name']} is a {f['type']}, not an object")
        defs = {d["name"]: d for d in datatypes[type_name]}
        if name not in defs:
            raise KeyError(f"{'.'.join(fields)}: no field {name!r} in {type_name}")
        f = defs[name]
        type_name = f["type"]
    return f
