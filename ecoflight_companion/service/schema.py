"""A small declarative schema for JSON request bodies: one table both validates a
body and describes it in OpenAPI 3.0.

A `Body` is a table of `Field`s (name, kind, default, description). Each
`Kind` of value (`Number`, `Choice`, `Flag`, `Triple`, `OneOf`) knows three
things: how to check and convert a decoded JSON value, the phrase that says
what it expects, and its OpenAPI schema. A refusal is
`BadRequest` with one sentence naming the field, the value given and what
was expected::

    margin -1 must be a number of metres from 0 to 50.

JSON numbers here are finite, not booleans, and have a float (a 400-digit
integer has none). This module holds no HTTP and no physics.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from ecoflight_companion.checks import clip, is_number
from ecoflight_companion.errors import InputError


class BadRequest(InputError):
    """A request body that does not follow the schema (HTTP 400)."""


def shown(value: object) -> str:
    """A client's value for a sentence: a string quoted, anything else as JSON, cut to
    60 characters.

    Example
    -------
    >>> shown(True), shown("x"), shown([1, 2])
    ('true', "'x'", '[1, 2]')
    """
    try:
        text = repr(value) if isinstance(value, str) else json.dumps(value)
    except (ValueError, TypeError, RecursionError):
        text = repr(type(value).__name__)
    return clip(text)


def _refuse(name: str, value: object, expected: str) -> BadRequest:
    return BadRequest(f"{name} {shown(value)} must be {expected}.")


class Kind:
    """A kind of value: `accepts` says whether a decoded JSON value is one, `expected`
    what one is (for the sentence), `openapi` its schema; `parse` checks and converts."""

    expected: str

    def accepts(self, value: object) -> bool:
        raise NotImplementedError

    def parse(self, name: str, value: object) -> object:
        """`value` as this kind, or BadRequest naming `name`, the value and `expected`."""
        if not self.accepts(value):
            raise _refuse(name, value, self.expected)
        return value

    def openapi(self) -> dict:
        raise NotImplementedError


@dataclass(frozen=True)
class Number(Kind):
    """A finite number from `minimum` to `maximum` (above `minimum` when
    `exclusive_minimum`), in `unit`; parsed to float."""

    minimum: float
    maximum: float
    unit: str
    exclusive_minimum: bool = False

    def accepts(self, value: object) -> bool:
        if not is_number(value):
            return False
        low_ok = value > self.minimum if self.exclusive_minimum else value >= self.minimum
        return low_ok and value <= self.maximum

    @property
    def expected(self) -> str:
        if self.exclusive_minimum:
            return f"a number of {self.unit} above {self.minimum:g} and at most {self.maximum:g}"
        return f"a number of {self.unit} from {self.minimum:g} to {self.maximum:g}"

    def parse(self, name: str, value: object) -> float:
        return float(super().parse(name, value))

    def openapi(self) -> dict:
        schema: dict[str, Any] = {"type": "number", "minimum": self.minimum,
                                  "maximum": self.maximum}
        if self.exclusive_minimum:
            schema["exclusiveMinimum"] = True  # OpenAPI 3.0: a flag on "minimum"
        schema["description"] = self.unit
        return schema


@dataclass(frozen=True)
class Choice(Kind):
    """One of a few strings (or exactly one: ``Choice(("auto",))``)."""

    values: tuple[str, ...]

    @property
    def expected(self) -> str:
        if len(self.values) == 1:
            return json.dumps(self.values[0])
        return f"one of {', '.join(self.values)}"

    def accepts(self, value: object) -> bool:
        return isinstance(value, str) and value in self.values

    def openapi(self) -> dict:
        return {"type": "string", "enum": list(self.values)}


@dataclass(frozen=True)
class Flag(Kind):
    """true or false."""

    expected: str = "true or false"

    def accepts(self, value: object) -> bool:
        return isinstance(value, bool)

    def openapi(self) -> dict:
        return {"type": "boolean"}


@dataclass(frozen=True)
class Triple(Kind):
    """Three named numbers: a JSON array in that order, or (`as_object`) an object with
    exactly those keys. Parsed to a tuple of floats in the order of `members`.

    `shape` says what a value of the wrong shape should have been; a member out
    of its range is named: ``goal lat 91 must be a number of degrees from -90 to 90.``
    """

    members: tuple[tuple[str, Number], ...]
    shape: str
    as_object: bool = False
    description: str | None = None

    @property
    def expected(self) -> str:
        return self.shape

    def accepts(self, value: object) -> bool:
        return isinstance(value, dict if self.as_object else list)

    def parse(self, name: str, value: object) -> tuple[float, ...]:
        names = [member for member, _ in self.members]
        if self.as_object:
            ordered = ([value[k] for k in names] if isinstance(value, dict)
                       and set(value) == set(names) else None)
        else:
            ordered = value if isinstance(value, list) and len(value) == len(names) else None
        if ordered is None or not all(is_number(v) for v in ordered):
            raise _refuse(name, value, self.shape)
        for (member, number), given in zip(self.members, ordered, strict=True):
            number.parse(f"{name} {member}", given)
        return tuple(float(v) for v in ordered)

    def openapi(self) -> dict:
        ranges = ", ".join(f"{member} {number.minimum:g}..{number.maximum:g} {number.unit}"
                           for member, number in self.members)
        description = f"{self.description + ': ' if self.description else ''}{ranges}"
        if self.as_object:
            return {"type": "object", "required": [m for m, _ in self.members],
                    "additionalProperties": False, "description": description,
                    "properties": {m: number.openapi() for m, number in self.members}}
        return {"type": "array", "items": {"type": "number"}, "minItems": len(self.members),
                "maxItems": len(self.members), "description": description}


@dataclass(frozen=True)
class OneOf(Kind):
    """The first of `kinds` that `accepts` the value parses it (a `Triple` accepts its
    JSON type, then refuses with its own sentence); a value none accepts is refused
    with `expected`.

    Example
    -------
    >>> speed = OneOf((Choice(("auto",)), Number(0, 150, "m/s", exclusive_minimum=True)))
    >>> speed.parse("speed", "auto"), speed.parse("speed", 8)
    ('auto', 8.0)
    >>> try:
    ...     speed.parse("speed", 0)
    ... except BadRequest as error:
    ...     print(error)
    speed 0 must be "auto" or a number of m/s above 0 and at most 150.
    """

    kinds: tuple[Kind, ...]
    #: What a value none accepts should have been; by default the kinds' phrases joined.
    phrase: str | None = None

    @property
    def expected(self) -> str:
        return self.phrase or " or ".join(kind.expected for kind in self.kinds)

    def parse(self, name: str, value: object) -> object:
        for kind in self.kinds:
            if kind.accepts(value):
                return kind.parse(name, value)
        raise _refuse(name, value, self.expected)

    def openapi(self) -> dict:
        return {"oneOf": [kind.openapi() for kind in self.kinds]}


@dataclass(frozen=True)
class Field:
    """One key of a body: its kind, its default (`required` keys have none) and what it
    means, for the OpenAPI description."""

    name: str
    kind: Kind
    default: object = None
    required: bool = False
    description: str | None = None

    def openapi(self) -> dict:
        schema = self.kind.openapi()
        if self.default is not None:
            schema["default"] = self.default
        elif not self.required:
            schema["nullable"] = True  # null: the key left out
        if self.description:
            schema["description"] = self.description
        return schema


@dataclass(frozen=True)
class Body:
    """A JSON object with the keys `fields` and no others.

    Example
    -------
    >>> body = Body((Field("end", Choice(("land", "rtl")), default="land"),))
    >>> body.parse({})
    {'end': 'land'}
    >>> body.parse({"end": "hover"})
    Traceback (most recent call last):
    ecoflight_companion.service.schema.BadRequest: end 'hover' must be one of land, rtl.
    >>> body.openapi()["properties"]["end"]
    {'type': 'string', 'enum': ['land', 'rtl'], 'default': 'land'}
    """

    fields: Sequence[Field]
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(f.name for f in self.fields))

    def parse(self, body: object) -> dict:
        """The body's values by key (defaults filled in), or BadRequest for the first
        problem: not an object, an unknown key, a missing key, a bad value."""
        if not isinstance(body, dict):
            raise BadRequest(f"the body must be a JSON object, got {type(body).__name__}.")
        unknown = sorted(set(body) - set(self.names))
        if unknown:
            raise BadRequest(f"unknown key {shown(unknown[0])}; expected "
                             f"{', '.join(self.names)}.")
        values = {}
        for spec in self.fields:
            if spec.name not in body:
                if spec.required:
                    raise BadRequest(f"the key {spec.name!r} is missing; expected "
                                     f"{spec.kind.expected}.")
                values[spec.name] = spec.default
            elif spec.default is None and body[spec.name] is None and not spec.required:
                values[spec.name] = None  # null: the same as leaving the key out
            else:
                values[spec.name] = spec.kind.parse(spec.name, body[spec.name])
        return values

    def openapi(self) -> dict:
        return {"type": "object", "additionalProperties": False,
                "required": [f.name for f in self.fields if f.required],
                "properties": {f.name: f.openapi() for f in self.fields}}


__all__ = ["BadRequest", "Body", "Field", "Kind", "Number", "Choice", "Flag", "Triple", "OneOf",
           "shown", "is_number"]
