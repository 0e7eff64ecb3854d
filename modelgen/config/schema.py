"""The config as a JSON Schema (`modelgen schema`), derived from the loader's own SCHEMA, so that
editors with TOML schema support (taplo, Even Better TOML) complete and check keys. The loader
checks more (sizes, ranges, physics); the schema is what an editor can know without the model."""
from __future__ import annotations

import json

from modelgen.about import __version__
from modelgen.config.types import ESTIMATORS, PREDICTIONS, SCHEMA

SCHEMA_FILE = "modelgen.schema.json"   # beside the shipped configs; their first line points to it

NUMBER = {"type": "number"}
STRING_OR_NUMBER = {"type": ["number", "string"]}
ENUMS = {("lqr", "gains"): ["discrete", "continuous"], ("firmware", "scalar"): ["float", "double"],
         ("estimator", "kind"): list(ESTIMATORS), ("estimator", "predict"): list(PREDICTIONS)}
ARRAYS_OF_STRINGS = {("lqr", "derivative_cap_coordinates")}
MATRICES = {("lqr", "Q"), ("lqr", "R")}
# tables keyed by the model's names: parameters by parameter, the bands and x0 by coordinate or state
NAMED = {("parameters",): NUMBER, ("simulation", "tol_q"): NUMBER, ("simulation", "fall_q"): NUMBER,
         ("simulation", "x0"): STRING_OR_NUMBER}


def _leaf(path: tuple, kind) -> dict:
    if path in ENUMS:
        return {"type": "string", "enum": ENUMS[path]}
    if path in NAMED:
        return {"type": "object", "additionalProperties": NAMED[path]}
    if kind is str:
        return {"type": "string"}
    if kind is bool:
        return {"type": "boolean"}
    if kind is int:
        return {"type": "integer"}
    if kind is float:
        return NUMBER
    if kind is list:
        if path in ARRAYS_OF_STRINGS:
            return {"type": "array", "items": {"type": "string"}}
        if path in MATRICES:
            return {"type": "array", "items": {"type": "array", "items": NUMBER}}
        return {"type": "array", "items": NUMBER}
    if path == ("simulation", "substeps"):
        return {"oneOf": [{"type": "integer", "minimum": 1, "maximum": 64}, {"const": "auto"}]}
    return {}


def json_schema() -> dict:
    props = {}
    for key, kind in SCHEMA.items():
        if isinstance(kind, dict):
            props[key] = {"type": "object", "additionalProperties": False,
                          "properties": {k: _leaf((key, k), v) for k, v in kind.items()}}
        else:
            props[key] = _leaf((key,), kind)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": "https://modelgen.invalid/modelgen.schema.json",
            "title": f"modelgen build config (modelgen {__version__})",
            "description": "A modelgen TOML config: the model, its parameters, LQR weights, firmware and the "
                           "optional tables. `modelgen build` checks every value against the model as well.",
            "type": "object", "additionalProperties": False, "required": ["model"], "properties": props}


def schema_text() -> str:
    return json.dumps(json_schema(), indent=2, sort_keys=True) + "\n"
