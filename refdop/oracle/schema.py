"""The JSON Schema of the oracle's manifests (both kinds), and the validator `check` runs.

MANIFEST_SCHEMA is a JSON Schema (draft 2020-12) of manifest.json: a `vectors` suite or an
implementation's `results`. `python -m refdop.oracle schema` prints it; the committed copy
is docs/spec/manifest.schema.json (a test keeps the two equal). Any JSON Schema validator
accepts what `validate` accepts; `validate` implements the keywords the schema uses (type,
const, enum, properties, required, additionalProperties, propertyNames, minProperties,
items, minItems, maxItems, minimum, maximum, minLength, pattern, $ref, if/then/else) and
reports the first violation as one line naming where it is.

What a schema cannot say, `suite.read_manifest` checks next: unique case names, a
case's stage equal to its name's first part, and a vectors manifest's digest.
"""

from __future__ import annotations

import json
import re

from refdop.oracle.files import ALLOWED_DTYPES

SCHEMA = "refdop-oracle"
SCHEMA_VERSION = 2
NAME = r"^[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*$"
FILE = r"^(?!(.*/)?\.\.?(/|$))[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*\.npy$"
STAGES = ("sim", "obs", "nn", "td", "adam", "update", "eq2", "eq3", "search")
MAX_SEED = 2**63 - 1


def _obj(required: list[str], properties: dict, **kw) -> dict:
    return {"type": "object", "required": required, "properties": properties,
            "additionalProperties": False, **kw}


def _map(value: dict, **kw) -> dict:
    """An object whose keys are field names and whose values are `value`."""
    return {"type": "object", "propertyNames": {"$ref": "#/$defs/name"},
            "additionalProperties": value, **kw}


_HEAD = {"schema": {"const": SCHEMA}, "schema_version": {"const": SCHEMA_VERSION}}
_ARRAY = {"file": {"$ref": "#/$defs/file"}, "dtype": {"enum": list(ALLOWED_DTYPES)},
          "shape": {"type": "array", "items": {"type": "integer", "minimum": 0},
                    "maxItems": 8},
          "sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$",
                     "description": "64 lower-case hex digits"}}
_SCALAR = {"type": ["string", "number", "boolean", "null"]}

MANIFEST_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": f"urn:refdop:oracle-manifest:{SCHEMA_VERSION}",
    "title": "refdop oracle manifest.json (a vectors suite, or an implementation's results)",
    "type": "object",
    "required": ["schema", "schema_version", "kind"],
    "properties": {**_HEAD, "kind": {"enum": ["vectors", "results"]}},
    "if": {"properties": {"kind": {"const": "vectors"}}},
    "then": {"$ref": "#/$defs/vectors"},
    "else": {"$ref": "#/$defs/results"},
    "$defs": {
        "name": {"type": "string", "pattern": NAME,
                 "description": "a name of letters, digits and '_' parts joined by dots"},
        "file": {"type": "string", "pattern": FILE,
                 "description": "a relative path inside the directory ending in .npy"},
        "input": _obj(["file", "dtype", "shape", "sha256"], _ARRAY),
        "tolerance": {
            "type": "object", "required": ["kind"], "additionalProperties": False,
            "properties": {"kind": {"enum": ["exact", "close"]},
                           "atol": {"type": "number", "minimum": 0},
                           "rtol": {"type": "number", "minimum": 0}},
            "if": {"properties": {"kind": {"const": "close"}}},
            "then": {"required": ["kind", "atol", "rtol"]},
            "else": {"maxProperties": 1}},
        "output": _obj(["file", "dtype", "shape", "sha256", "tolerance", "required", "bitwise"],
                       {**_ARRAY, "tolerance": {"$ref": "#/$defs/tolerance"},
                        "required": {"type": "boolean"}, "bitwise": {"type": "boolean"}}),
        "case": _obj(["name", "stage", "kind", "doc", "precision", "params", "inputs",
                      "outputs"], {
            "name": {"$ref": "#/$defs/name"}, "stage": {"enum": list(STAGES)},
            "kind": {"type": "string", "pattern": "^[a-z0-9_]+$"},
            "doc": {"type": "string", "minLength": 1},
            "precision": {"enum": ["float64", "float32"]},
            "params": {"type": "object",
                       "additionalProperties": {"anyOf": [_SCALAR, {"type": "array"}]}},
            "inputs": _map({"$ref": "#/$defs/input"}),
            "outputs": _map({"$ref": "#/$defs/output"}, minProperties=1)}),
        "vectors": _obj(["schema", "schema_version", "kind", "refdop_version", "command",
                         "config", "digest", "cases"], {
            **_HEAD, "kind": {"const": "vectors"},
            "refdop_version": {"type": "string", "minLength": 1},
            "command": {"type": "string", "minLength": 1},
            "config": _obj(["seed", "stages"], {
                "seed": {"type": "integer", "minimum": 0, "maximum": MAX_SEED},
                "stages": {"type": "array", "items": {"enum": list(STAGES)}}}),
            "digest": {"type": "string", "pattern": "^[0-9a-f]{64}$",
                       "description": "64 lower-case hex digits"},
            "cases": {"type": "array", "items": {"$ref": "#/$defs/case"}, "minItems": 1}}),
        "result_output": _obj(["file"], _ARRAY),
        "result_case": _obj(["name", "outputs"], {
            "name": {"$ref": "#/$defs/name"},
            "outputs": _map({"$ref": "#/$defs/result_output"})}),
        "results": _obj(["schema", "schema_version", "kind", "implementation", "cases"], {
            **_HEAD, "kind": {"const": "results"},
            "implementation": {"type": "string", "minLength": 1,
                               "description": "a non-empty string naming the implementation"},
            "command": {"type": "string"}, "config": {"type": "object"},
            "cases": {"type": "array", "items": {"$ref": "#/$defs/result_case"}}}),
    },
}


def schema_text() -> str:
    """The schema as the committed docs/spec/manifest.schema.json holds it."""
    return json.dumps(MANIFEST_SCHEMA, indent=1) + "\n"


# --- the validator ------------------------------------------------------------------------------
_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def _is(value, t: str) -> bool:
    if t == "null":
        return value is None
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, _TYPES[t])


def _json_type(value) -> str:
    for t in ("null", "boolean", "integer", "number", "string", "array", "object"):
        if _is(value, t):
            return t
    return type(value).__name__


def _short(value) -> str:
    text = json.dumps(value) if _json_type(value) != type(value).__name__ else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _resolve(ref: str) -> dict:
    if not ref.startswith("#/$defs/"):
        raise ValueError(f"unsupported $ref {ref}")
    return MANIFEST_SCHEMA["$defs"][ref[len("#/$defs/"):]]


def _error(value, s: dict, where: str) -> str | None:
    """The first violation of schema `s` by `value` at `where`, or None."""
    if "$ref" in s:
        err = _error(value, _resolve(s["$ref"]), where)
        if err:
            return err
    if "type" in s:
        types = s["type"] if isinstance(s["type"], list) else [s["type"]]
        if not any(_is(value, t) for t in types):
            return f"{where} must be {' or '.join(types)}, got {_json_type(value)} {_short(value)}"
    if "const" in s and (value != s["const"] or _json_type(value) != _json_type(s["const"])):
        return f"{where} must be {_short(s['const'])}, got {_short(value)}"
    if "enum" in s and not any(value == e and _json_type(value) == _json_type(e)
                               for e in s["enum"]):
        return f"{where} must be one of {', '.join(map(_short, s['enum']))}; got {_short(value)}"
    if "anyOf" in s and all(_error(value, sub, where) for sub in s["anyOf"]):
        return _error(value, s["anyOf"][0], where)
    if isinstance(value, str):
        if len(value) < s.get("minLength", 0):
            return f"{where} must be a non-empty string"
        if "pattern" in s and not re.search(s["pattern"], value):
            return f"{where} = {_short(value)} is not {s.get('description', s['pattern'])}"
    if _is(value, "number"):
        if "minimum" in s and value < s["minimum"]:
            return f"{where} must be >= {s['minimum']}, got {_short(value)}"
        if "maximum" in s and value > s["maximum"]:
            return f"{where} must be <= {s['maximum']}, got {_short(value)}"
    if isinstance(value, list):
        if len(value) < s.get("minItems", 0):
            return f"{where} must have at least {s['minItems']} item(s)"
        if len(value) > s.get("maxItems", len(value)):
            return f"{where} must have at most {s['maxItems']} items, got {len(value)}"
        for i, item in enumerate(value):
            if "items" in s and (err := _error(item, s["items"], f"{where}[{i}]")):
                return err
    if isinstance(value, dict):
        err = _object_error(value, s, where)
        if err:
            return err
    if "if" in s and _error(value, s["if"], where) is None and "then" in s:
        return _error(value, s["then"], where)
    if "if" in s and _error(value, s["if"], where) is not None and "else" in s:
        return _error(value, s["else"], where)
    return None


def _object_error(value: dict, s: dict, where: str) -> str | None:
    for k in s.get("required", ()):
        if k not in value:
            return f"{where} lacks the required field {k!r}"
    if len(value) < s.get("minProperties", 0):
        return f"{where} must have at least {s['minProperties']} field(s)"
    if len(value) > s.get("maxProperties", len(value)):
        return f"{where} has fields {sorted(value)}; only {s['maxProperties']} allowed here"
    props = s.get("properties", {})
    for k, v in value.items():
        at = f"{where}.{k}"
        if "propertyNames" in s and (err := _error(k, s["propertyNames"], f"{where} key")):
            return err
        if k in props:
            err = _error(v, props[k], at)
        elif s.get("additionalProperties") is False:
            allowed = ", ".join(props) or "none"
            return f"{where} has an unknown field {k!r} (allowed: {allowed})"
        elif isinstance(s.get("additionalProperties"), dict):
            err = _error(v, s["additionalProperties"], at)
        else:
            err = None
        if err:
            return err
    return None


def validate(manifest, head_only: bool = False) -> str | None:
    """The first violation of MANIFEST_SCHEMA by a parsed manifest.json, as one line, or None.
    head_only checks only `schema`, `schema_version` and `kind`."""
    if head_only:
        head = {k: MANIFEST_SCHEMA[k] for k in ("type", "required", "properties")}
        return _error(manifest, head, "manifest")
    return _error(manifest, MANIFEST_SCHEMA, "manifest")
