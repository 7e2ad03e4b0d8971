"""Bounded parsing of request bodies: no YAML alias expansion, capped nesting depth and node count; the study
body of a request as a dependency (StudyBodyDep).

A study is a small tree; anything deeper or larger than these caps is refused before it reaches pydantic, the
study expansion or the store (a 500-byte YAML alias bomb would otherwise expand to gigabytes, and deep JSON
overflows the recursion of deepcopy and validation).
"""

from __future__ import annotations

import json
from typing import Annotated, Any

import yaml
from fastapi import Depends
from pydantic import ValidationError
from starlette.requests import Request

from ..study import StudyDefinition
from ..yamlload import NumberSafeLoader
from .deps import SettingsDep
from .errors import ProblemError, field_errors

MAX_DEPTH = 32  # levels of nested mappings and lists; a study needs about 6
MAX_NODES = 200_000  # scalars, lists and mappings in one body; a 1 MB body of numbers has about 150 000


class BodyError(ValueError):
    """A body that is not accepted; `status` is 400 (not JSON/YAML) or 422 (valid syntax, refused shape)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


class BoundedYamlLoader(NumberSafeLoader):
    """A safe loader (libyaml's, which caps its own nesting; exponent forms such as 1e10 read as floats) that
    refuses aliases (each alias is one more copy of its anchor's subtree when the data is used) and trees deeper
    than MAX_DEPTH or larger than MAX_NODES, before constructing any Python object."""

    def construct_document(self, node: yaml.Node) -> Any:
        _check_nodes(node)
        return super().construct_document(node)


def _check_nodes(root: yaml.Node) -> None:
    seen: set[int] = set()
    stack: list[tuple[yaml.Node, int]] = [(root, 1)]
    while stack:
        node, depth = stack.pop()
        if id(node) in seen:  # the composer hands an alias over as the very node of its anchor
            raise BodyError(422, "YAML aliases (*name) are not accepted: write the values out")
        seen.add(id(node))
        if len(seen) > MAX_NODES:
            raise BodyError(422, f"the body has more than {MAX_NODES} values")
        if isinstance(node, yaml.MappingNode | yaml.SequenceNode):
            if depth > MAX_DEPTH:
                raise BodyError(422, f"the body nests deeper than {MAX_DEPTH} levels")
            children = [c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode) else node.value
            stack.extend((child, depth + 1) for child in children)


def check_tree(data: Any) -> None:
    """Refuse parsed JSON deeper than MAX_DEPTH or with more than MAX_NODES values (iterative: no recursion)."""
    count = 0
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise BodyError(422, f"the body has more than {MAX_NODES} values")
        if isinstance(value, dict | list):
            if depth > MAX_DEPTH:
                raise BodyError(422, f"the body nests deeper than {MAX_DEPTH} levels")
            stack.extend((child, depth + 1) for child in (value.values() if isinstance(value, dict) else value))


def parse_body(raw: bytes, content_type: str) -> Any:
    """JSON (the default) or YAML (content type application/yaml, application/x-yaml or text/yaml)."""
    if "yaml" in content_type.lower():
        try:
            return yaml.load(raw, Loader=BoundedYamlLoader)  # noqa: S506 - a safe loader, bounded above
        except yaml.YAMLError as error:
            if "nesting depth" in str(error):
                raise BodyError(422, f"the body nests deeper than {MAX_DEPTH} levels") from None
            raise BodyError(400, f"the body is not valid YAML: {error}") from None
    try:
        data = json.loads(raw)
    except RecursionError:
        raise BodyError(422, f"the body nests deeper than {MAX_DEPTH} levels") from None
    except ValueError as error:  # JSONDecodeError and UnicodeDecodeError
        raise BodyError(400, f"the body is not valid JSON: {error}") from None
    check_tree(data)
    return data


async def read_body(request: Request, limit: int) -> bytes | None:
    """The request body, or None as soon as it exceeds `limit` bytes (also for chunked bodies without a length)."""
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
    return b"".join(chunks)


YAML_TYPES = ("application/yaml", "application/x-yaml", "text/yaml")


async def study_body(request: Request, settings: SettingsDep) -> StudyDefinition:
    """The request's StudyDefinition, as JSON or as YAML (content type application/yaml), bounded as above and
    validated strictly (the documented types, no coercion); a refused body is answered as a problem: 413 over
    TTBI_MAX_REQUEST_BYTES, 415 neither JSON nor YAML, 400 malformed, 422 refused or an invalid study."""
    raw = await read_body(request, settings.max_request_bytes)
    if raw is None:
        raise ProblemError(413, "Request too large", f"the limit is {settings.max_request_bytes} bytes")
    content_type = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    if content_type not in ("application/json", *YAML_TYPES) and not content_type.endswith("+json"):
        raise ProblemError(415, "Unsupported media type", f"'{content_type}' is not accepted; send application/json "
                           "or application/yaml")
    try:
        data = parse_body(raw, content_type)
    except BodyError as error:
        title = "Malformed body" if error.status == 400 else "Body refused"
        raise ProblemError(error.status, title, str(error), errors=[{"field": "body", "message": str(error)}]) from None
    try:
        return StudyDefinition.model_validate(data, strict=True)
    except ValidationError as error:
        errors = field_errors(error.errors())
        raise ProblemError(422, "Invalid study", "; ".join(f"{e['field']}: {e['message']}" for e in errors),
                           errors=errors) from None


StudyBodyDep = Annotated[StudyDefinition, Depends(study_body)]
