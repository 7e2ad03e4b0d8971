"""The schema's base class (strict: nothing is coerced), its error messages and shared constants."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

GRAVITY = 9.81  # m/s², standard gravity used for all weights


DEFAULT_TRACK_LENGTH = 56.0  # m, the paper's section of interest (12 m of track on each side of its 32 m bridge)


def whole_number(value: object) -> object:
    # JSON and JSON Schema count 2.0 as an integer, so an integer field takes it; 2.5, true and "2" stay refused.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


class _Schema(BaseModel):
    # Strict: a number is a number (never a bool or a string such as "100" coerced to one), an integer an integer,
    # and NaN or infinity is refused as not finite rather than failing a bound with a confusing message.
    model_config = ConfigDict(extra="forbid", validate_assignment=False, strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _whole_numbers(cls, data: object) -> object:
        # An integer field takes a whole number written as 2.0 (see whole_number); done here rather than in an
        # annotated type, which would lose the fields' bounds in the JSON Schema.
        if isinstance(data, dict):
            integers = {name for name, field in cls.model_fields.items() if field.annotation in (int, int | None)}
            if any(isinstance(data.get(name), float) for name in integers):
                return {key: whole_number(value) if key in integers else value for key, value in data.items()}
        return data


_KINDS = {bool: "a boolean", str: "a string", int: "an integer", float: "a number", list: "a list", dict: "a mapping",
          type(None): "null"}


def error_message(error: dict) -> str:
    """One pydantic error as users read it: NaN and infinities are 'not a finite number' (not a bound they miss),
    and a value of the wrong type is named with its type ('got a string "100"'), since nothing is coerced."""
    kind, given = error.get("type", ""), error.get("input")
    if kind == "finite_number":
        return f"{given!r} is not a finite number"
    message = error["msg"]
    if kind.endswith("_type") or kind in ("literal_error", "enum"):
        shown = repr(given) if not isinstance(given, dict | list) else type(given).__name__
        if len(shown) > 40:
            shown = shown[:37] + "..."
        message += f", got {_KINDS.get(type(given), type(given).__name__)}" + (
            f" {shown}" if not isinstance(given, dict | list | type(None)) else "")
    return message


PositiveFloat = Annotated[float, Field(gt=0)]


FrequencyPair = Annotated[list[float], Field(min_length=2, max_length=2)]  # [f_a, f_b], Hz
