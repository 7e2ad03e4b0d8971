"""The StudyDefinition body of the OpenAPI schema, as strict as the validation behind it.

pydantic's own schema of StudyDefinition says only "an object" for `base` and "a list or a mapping" for every axis.
Here `base` is the solver's Model schema (every field optional: each has a default) and `axes` names every model
path an axis can set, each with the values that path takes (a list, a mapping label -> value, or for numbers a
range {from, to, step}). What is left to the server is what JSON Schema cannot say: the model's cross-field
rules (the bridge within the track, the time step against the speed, ...) and the server's limits.
"""

from __future__ import annotations

import re
from typing import Any

from solver import Model

from ..study import MAX_LABEL, SPEED_UNITS, StudyDefinition
from .deps import CHANNEL_PATTERN

REF = "#/components/schemas/{model}"


def _targets(schema: dict, components: dict) -> list[dict]:
    """The object schemas a field's schema refers to (through $ref, anyOf and oneOf), to descend into."""
    if "$ref" in schema:
        return [components[schema["$ref"].rsplit("/", 1)[1]]]
    return [target for member in schema.get("anyOf", []) + schema.get("oneOf", [])
            for target in _targets(member, components)]


def _value_schema(schema: dict) -> dict:
    """A field's schema as an axis value: without its default, title and description (kept on the field)."""
    return {k: v for k, v in schema.items() if k not in ("default", "title", "description")}


def model_paths(model_schema: dict, components: dict) -> tuple[dict[str, dict], dict[str, dict]]:
    """Every dotted path of the model (objects and their fields, every vehicle kind's) -> the schema of its value;
    and for mappings such as output.points, a pattern of their entries' paths (output.points.A) -> the entry's."""
    paths: dict[str, list[dict]] = {}
    entries: dict[str, dict] = {}

    def walk(node: dict, prefix: str) -> None:
        for name, field in node.get("properties", {}).items():
            path = prefix + name
            paths.setdefault(path, [])
            value = _value_schema(field)
            if value not in paths[path]:
                paths[path].append(value)
            if isinstance(field.get("additionalProperties"), dict):
                entries[f"^{re.escape(path)}\\.[^.]+$"] = field["additionalProperties"]
            for target in _targets(field, components):
                walk(target, path + ".")

    walk(model_schema, "")
    merged = {path: schemas[0] if len(schemas) == 1 else {"anyOf": schemas} for path, schemas in paths.items()}
    return merged, entries


def _is_number(schema: dict) -> bool:
    return schema.get("type") in ("number", "integer")


def axis_schema(path: str, value: dict) -> dict:
    """The values of an axis over `path`: a list, a mapping label -> value, or for a number a range."""
    labels = {"type": "string", "maxLength": MAX_LABEL, "pattern": "^[^\\x00]*$"}
    forms: list[dict] = [
        {"type": "array", "minItems": 1, "items": value},
        {"type": "object", "minProperties": 1, "propertyNames": labels, "additionalProperties": value,
         # A mapping with the keys of a range and no others is a range (below).
         "not": {"required": ["from", "to", "step"], "propertyNames": {"enum": ["from", "to", "step", "unit"]}}},
    ]
    members = [value, *value.get("anyOf", [])]
    if any(_is_number(member) for member in members):
        # Integers give integer values: a range over an integer field counts in integers (service/study.py).
        integer = all(member.get("type") in ("integer", "null") for member in members if "type" in member)
        number = {"type": "integer" if integer else "number"}
        range_form: dict[str, Any] = {
            "type": "object", "required": ["from", "to", "step"], "additionalProperties": False,
            "properties": {"from": number, "to": number, "step": {**number, "exclusiveMinimum": 0}},
            "description": "from, from + step, ... up to to (included when a step lands on it)"}
        if path.rsplit(".", 1)[-1] == "speed":
            range_form["properties"]["unit"] = {"enum": list(SPEED_UNITS)}
        forms.append(range_form)
    return {"anyOf": forms}


def study_definition_schema(components: dict) -> dict:
    """StudyDefinition's schema for the OpenAPI components; the Model and its parts are added to `components`."""
    model = Model.model_json_schema(ref_template=REF)
    for name, schema in model.pop("$defs", {}).items():
        if name in components and components[name] != schema:
            raise ValueError(f"the model's schema {name} clashes with the API schema of that name")
        components[name] = schema
    components["Model"] = model
    definition = StudyDefinition.model_json_schema(ref_template=REF)
    definition.pop("$defs", None)
    properties = definition["properties"]
    properties["base"] = {"allOf": [{"$ref": REF.format(model="Model")}],
                          "description": properties["base"].get("description", "")}
    paths, entries = model_paths(model, components)
    properties["axes"] = {
        "type": "object", "description": properties["axes"].get("description", ""),
        "properties": {path: axis_schema(path, value) for path, value in paths.items()},
        "patternProperties": {pattern: axis_schema(pattern, value) for pattern, value in entries.items()},
        "additionalProperties": False,
    }
    properties["channels"]["items"] = {"type": "string", "pattern": CHANNEL_PATTERN}
    return definition
