"""The bundle schema: every key, type, limit and physically possible value of a submission
bundle, checked in one place for ``verify`` and the site build alike.

A bundle comes from a stranger, so it is checked in this order before anything else reads it:

1. :func:`check_size`: the file's size (from ``stat``, before it is read) against
   :data:`MAX_BUNDLE_BYTES`.
2. :func:`check_text_nesting`: the nesting depth of the JSON text against :data:`MAX_DEPTH`,
   without parsing it (so a 100000-deep list cannot reach the recursive JSON parser).
3. :func:`check_json`: on the parsed value, without recursion: nesting depth, string lengths
   (:data:`MAX_STRING_CHARS`), members per array or object (:data:`MAX_ITEMS`), every number
   finite (a JSON ``1e400`` reads as infinite), integers within 64 bits, no key twice in one
   object, text encodable as UTF-8.
4. :func:`check_bundle`: the pydantic models below (extra keys forbidden, strict types: no bool
   for an int, no string for a number) and the values a real run can have.

Every refusal is a :class:`SchemaError` naming the JSON path of the field
(``runs[0].rows[3].value``) and what was expected, on one line.

Values a run can have (``runs[i]``): seeds, stages, step counts and wall times are never
negative; ``num_images``, ``eval_index``, ``num_threads`` and the steps of a trained stage are at
least 1 (the untrained model's record, stage 0, has 0 steps); times are ISO 8601 with a timezone
and a run does not finish before it was created. Every error value (MAE, RMSE, iMAE, iRMSE) is a
number from 0 to :data:`MAX_VALUE`, and of one cell, RMSE >= MAE and iRMSE >= iMAE (the root mean
square of errors is never below their mean absolute value; both are 0 only together), up to a
relative :data:`ROUNDING` for float rounding. A run whose error values are all 0 is refused: no
depth-completion model predicts every pixel of every evaluation image exactly. Loss values and
wall times are within +-:data:`MAX_VALUE` too.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import math
import re
from itertools import repeat
from typing import Annotated, Any, Iterator, Literal, Optional

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    model_validator,
    with_config,
)
from pydantic_core import PydanticCustomError
from typing_extensions import TypedDict

from uncle_bench.evaluation.specs import METRICS

__all__ = [
    "MAX_BUNDLE_BYTES",
    "MAX_DATASETS",
    "MAX_DEPTH",
    "MAX_ITEMS",
    "MAX_NAME_CHARS",
    "MAX_STRING_CHARS",
    "MAX_VALUE",
    "ROUNDING",
    "BundleModel",
    "SchemaError",
    "check_bundle",
    "check_json",
    "check_size",
    "check_text_nesting",
    "json_depth",
    "json_object_pairs",
]

#: Largest bundle file read, in bytes (32 MiB). The committed smoke bundle of the six built-in
#: strategies is 111916 bytes (18.7 kB a run, 66 logged loss values each). A run of the ``quick``
#: preset logs 15 read-outs per stage (300 steps, every 20th) of up to 8 loss terms: those runs
#: copied as a 3-seed x 6-strategy x 5-sequence quick bundle (90 runs) write 4.4 MiB (51 kB a
#: run) and load in about 1.4 s. 32 MiB leaves 7 times that; a bundle of that size loads in
#: about 7 s and 220 MB of memory (a 200 MB file took 1.4 GB).
MAX_BUNDLE_BYTES = 32 * 1024 * 1024
#: Deepest nesting of arrays and objects, the bundle itself being level 1. Real bundles reach 7
#: (``runs[0].config.train.schedule[0]``); plugin options may nest a little deeper.
MAX_DEPTH = 32
#: Longest string (and object key), in characters: a file path's length on Linux (PATH_MAX).
MAX_STRING_CHARS = 4096
#: Longest name, version, id or device description.
MAX_NAME_CHARS = 200
#: Most members of one array or object (a run's logged losses are the longest list: a quick run
#: has about 360).
MAX_ITEMS = 100_000
#: Most datasets in one sequence (every sequence registered here has 3).
MAX_DATASETS = 16
#: Largest magnitude of an error value, a loss value or a wall time. A float32 (or bfloat16)
#: prediction reaches at most 3.4e38 m (an MAE of 3.4e41 mm) and at least 1.4e-45 m (an iMAE of
#: 7.1e47 1/km), so no real run exceeds it; its square, and sums over many seeds, stay finite
#: where the site averages and draws the values.
MAX_VALUE = 1e48
#: Relative tolerance of RMSE >= MAE and iRMSE >= iMAE for float rounding.
ROUNDING = 1e-9
#: Integers a bundle may hold (64-bit signed, as the results database stores them).
INT_RANGE = (-(2**63), 2**63 - 1)


class SchemaError(ValueError):
    """A bundle breaks the schema: ``where`` is the JSON path of the field (``runs[0].seed``;
    empty for the file itself), ``what`` what is wrong; ``str()`` is ``"where: what"``."""

    def __init__(self, where: str, what: str):
        super().__init__(f"{where}: {what}" if where else what)
        self.where = where
        self.what = what


# --------------------------------------------------------------------------------------------
# JSON paths
# --------------------------------------------------------------------------------------------

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def json_path(parts: Iterator[str | int] | tuple[str | int, ...]) -> str:
    """``("runs", 0, "rows", 3, "value")`` -> ``runs[0].rows[3].value``; a key that is not an
    identifier is quoted (``config['a b']``); the bundle itself is ``bundle``."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part == "[key]":  # pydantic's mark for a dict key
            out += " (the key)"
        elif len(part) > 40:
            out += f"[{part[:37] + '...'!r}]"
        elif _IDENTIFIER.fullmatch(part):
            out += f".{part}" if out else part
        else:
            out += f"[{part!r}]"
    return out or "bundle"


def _shown(value: Any) -> str:
    """A short JSON-like rendering of a refused value, for ``(got ...)``."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str) and len(value) > 60:
        return f"a string of {len(value)} characters"
    try:
        text = json.dumps(value, ensure_ascii=True)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# --------------------------------------------------------------------------------------------
# The file and the JSON value
# --------------------------------------------------------------------------------------------


def check_size(size: int) -> None:
    """Refuse a file of more than :data:`MAX_BUNDLE_BYTES` bytes."""
    if size > MAX_BUNDLE_BYTES:
        raise SchemaError("", f"the file is {size} bytes, more than the limit of "
                          f"{MAX_BUNDLE_BYTES} bytes ({MAX_BUNDLE_BYTES / 2**20:g} MiB)")


class _Duplicated(dict):
    """An object read from JSON in which ``key`` appears twice (reported by :func:`check_json`
    with the object's path)."""

    key: str = ""


def json_object_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` of ``json.loads`` that marks an object with a key twice."""
    out = dict(pairs)
    if len(out) == len(pairs):
        return out
    marked = _Duplicated(out)
    seen: set[str] = set()
    for key, _ in pairs:
        if key in seen:
            marked.key = key
            break
        seen.add(key)
    return marked


#: a JSON string, escapes included; an unterminated one runs to the end of the text (so every
#: match is linear and the scan as a whole too)
_STRING = re.compile(r'"(?:[^"\\]++|\\.?)*+(?:"|\Z)', re.S)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")
_TOKEN = re.compile(r'"(?:[^"\\]++|\\.?)*+(?:"|\Z)|[\[\]{},]', re.S)
_STEP = {"[": 1, "{": 1, "]": -1, "}": -1}


def check_text_nesting(text: str) -> None:
    """Refuse JSON text nested deeper than :data:`MAX_DEPTH`, naming the path where it goes too
    deep, without parsing it and without recursion."""
    brackets = _NOT_BRACKET.sub("", _STRING.sub("", text))
    if max(itertools.accumulate(map(_STEP.__getitem__, brackets)), default=0) <= MAX_DEPTH:
        return
    # too deep: walk the tokens again, keeping the path, to say where
    stack: list[list[Any]] = []  # [kind, key or index, awaiting a key]
    for match in _TOKEN.finditer(text):
        token = match.group()
        if token in "[{":
            if len(stack) == MAX_DEPTH:
                path = [entry[1] for entry in stack]
                raise SchemaError(json_path(path), f"nested deeper than {MAX_DEPTH} levels")
            stack.append([token, 0 if token == "[" else "?", token == "{"])
        elif token in "]}":
            if stack:
                stack.pop()
        elif token == ",":
            if stack and stack[-1][0] == "[":
                stack[-1][1] += 1
            elif stack:
                stack[-1][2] = True
        elif stack and stack[-1][0] == "{" and stack[-1][2]:
            try:
                stack[-1][1] = json.loads(token)
            except ValueError:
                stack[-1][1] = token
            stack[-1][2] = False
    raise SchemaError("", f"nested deeper than {MAX_DEPTH} levels")


def _nodes(value: Any) -> Iterator[tuple[Any, Any, int]]:
    """Every value inside ``value`` (itself included) as ``(value, link, depth)``, without
    recursion; ``link`` is ``(parent link, key or index)`` (``None`` for ``value`` itself)."""
    stack: list[tuple[Any, Any, int]] = [(value, None, 1)]
    while stack:
        item = stack.pop()
        yield item
        node, link, depth = item
        if type(node) is list:
            stack.extend(zip(node, zip(repeat(link), range(len(node))), repeat(depth + 1)))
        elif isinstance(node, dict):
            stack.extend(zip(node.values(), zip(repeat(link), node), repeat(depth + 1)))


def _path_of(link: Any) -> str:
    parts = []
    while link is not None:
        link, part = link
        parts.append(part)
    return json_path(tuple(reversed(parts)))


def json_depth(value: Any) -> int:
    """How deep arrays and objects nest in ``value`` (a scalar: 0, ``[]``: 1), without
    recursion."""
    return max((d for node, _, d in _nodes(value) if isinstance(node, (dict, list))), default=0)


def _text_problem(text: str) -> str | None:
    if len(text) > MAX_STRING_CHARS:
        return f"longer than {MAX_STRING_CHARS} characters (got {len(text)})"
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return "not valid Unicode text (a lone surrogate)"
    return None


def _container_problem(node: dict | list, link: Any, depth: int) -> tuple[Any, str | None]:
    if depth > MAX_DEPTH:
        return link, f"nested deeper than {MAX_DEPTH} levels"
    if len(node) > MAX_ITEMS:
        return link, f"more than {MAX_ITEMS} members (got {len(node)})"
    if isinstance(node, _Duplicated):
        return link, f"key {node.key!r} appears twice in one object"
    if isinstance(node, dict) and (max(map(len, node), default=0) > MAX_STRING_CHARS
                                   or not "".join(node).isascii()):
        for key in node:
            if (problem := _text_problem(key)) is not None:
                return (link, key), f"the key: {problem}"
    return link, None


def check_json(value: Any) -> None:
    """Refuse a JSON value (as ``json.loads`` gives it) that nests deeper than
    :data:`MAX_DEPTH`, holds a string or key longer than :data:`MAX_STRING_CHARS` or not
    encodable as UTF-8, an array or object of more than :data:`MAX_ITEMS` members, a number
    that is not finite, an integer beyond 64 bits or a key twice in one object."""
    low, high = INT_RANGE
    for node, link, depth in _nodes(value):
        kind = type(node)
        if kind is float:
            if math.isfinite(node):
                continue
            problem = (f"{node!r} is not valid bundle JSON (numbers must be finite; a number "
                       "beyond +-1.8e308 reads as infinite)")
        elif kind is str:
            if len(node) <= MAX_STRING_CHARS and node.isascii():
                continue
            problem = _text_problem(node)
        elif kind is int:
            if low <= node <= high:
                continue
            problem = "an integer beyond the 64-bit range"
        elif isinstance(node, (dict, list)):
            link, problem = _container_problem(node, link, depth)
        elif isinstance(node, float) and not math.isfinite(node):  # a float subclass
            problem = f"{node!r} is not a finite number"
        else:
            continue
        if problem is not None:
            raise SchemaError(_path_of(link), problem)


# --------------------------------------------------------------------------------------------
# Field types
# --------------------------------------------------------------------------------------------

#: the patterns of the string types below, with what they ask for (a refusal says it)
_PATTERNS = {
    r"^[^\x00-\x1f\x7f]+$": "text without control characters",
    r"^[0-9a-f]{64}$": "a SHA-256 hex digest (64 characters 0-9a-f)",
    r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$": "a run id (a lowercase "
    "UUID)",
}
_NAME, _HEX64, _UUID = _PATTERNS


def _timestamp(text: str) -> str:
    try:
        when = dt.datetime.fromisoformat(text)
        if when.tzinfo is None:
            raise ValueError(text)
        when.astimezone(dt.timezone.utc)
    except (ValueError, OverflowError):
        raise PydanticCustomError("bundle_time", "must be an ISO 8601 time with a timezone "
                                  "(e.g. 2026-01-31T12:00:00+00:00)") from None
    return text


#: a name, version, id or device description
Name = Annotated[str, StringConstraints(min_length=1, max_length=MAX_NAME_CHARS, pattern=_NAME)]
Hex64 = Annotated[str, StringConstraints(pattern=_HEX64)]
RunId = Annotated[str, StringConstraints(pattern=_UUID)]
Timestamp = Annotated[str, AfterValidator(_timestamp)]
Count = Annotated[int, Field(ge=1)]
Index = Annotated[int, Field(ge=0)]
Seconds = Annotated[float, Field(ge=0, le=MAX_VALUE)]


def _fail(at: tuple[str | int, ...], message: str) -> PydanticCustomError:
    """An error of a cross-field check: ``at`` is the field's path inside the model checked."""
    return PydanticCustomError("bundle_value", "{message}", {"message": message, "at": at})


_STRICT = ConfigDict(extra="forbid", strict=True)


class _Strict(BaseModel):
    model_config = _STRICT


# --------------------------------------------------------------------------------------------
# The models
# --------------------------------------------------------------------------------------------


class StrategyDecl(_Strict):
    name: Name
    uses_dataset_identity: bool


class PluginBlock(_Strict):
    distribution: Name
    version: Name
    strategies: list[StrategyDecl]


class Requested(_Strict):
    models: list[Name]
    strategies: list[Name]
    sequences: list[Name]
    seeds: list[Index]
    preset: Optional[Name]


# The records a run holds thousands of are TypedDicts: validated as strictly as the models, but
# about three times faster (no instance is built).


@with_config(_STRICT)
class PluginRecord(TypedDict):
    kind: Literal["models", "strategies", "datasets"]
    name: Name
    distribution: Name
    version: Name


@with_config(_STRICT)
class StageRecord(TypedDict):
    stage: Index
    train_dataset: Optional[Name]
    stage_key: Hex64
    steps: Index
    wall_time_s: Seconds


def _stage_steps(record: StageRecord) -> StageRecord:
    stage, steps = record["stage"], record["steps"]
    if stage == 0 and steps != 0:
        raise _fail(("steps",), f"must be 0 for stage 0, the untrained model (got {steps})")
    if stage >= 1 and steps < 1:
        raise _fail(("steps",), f"must be >= 1 for a trained stage (got {steps})")
    return record


@with_config(_STRICT)
class LossRecord(TypedDict):
    stage: Count
    step: Count
    name: Name
    value: Annotated[float, Field(ge=-MAX_VALUE, le=MAX_VALUE)]


@with_config(_STRICT)
class Row(TypedDict):
    stage: Index
    eval_dataset: Name
    eval_index: Annotated[int, Field(ge=1, le=MAX_DATASETS)]
    metric: Literal[METRICS]  # type: ignore[valid-type]
    value: Annotated[float, Field(ge=0, le=MAX_VALUE)]
    unit: Name
    num_images: Count


#: (the lower, the upper) metric of each pair whose upper is never below its lower
_BOUNDS = (("mae", "rmse"), ("imae", "irmse"))


class RunRecord(_Strict):
    run_id: RunId
    model: Name
    strategy: Name
    sequence: Name
    datasets: Annotated[list[Name], Field(min_length=1, max_length=MAX_DATASETS)]
    seed: Index
    preset: Optional[Name]
    status: Name
    config: dict[str, Any]
    config_hash: Hex64
    harness_version: Name
    protocol_version: Name
    torch_version: Name
    num_threads: Optional[Count]
    device: Name
    data_fingerprints: dict[Name, Hex64]
    plugins: list[PluginRecord]
    wall_time_s: Optional[Seconds]
    created_at: Timestamp
    finished_at: Optional[Timestamp]
    stages: list[Annotated[StageRecord, AfterValidator(_stage_steps)]]
    losses: list[LossRecord]
    rows: list[Row]

    @model_validator(mode="after")
    def _physical(self) -> RunRecord:
        if self.finished_at is not None and (dt.datetime.fromisoformat(self.finished_at)
                                             < dt.datetime.fromisoformat(self.created_at)):
            raise _fail(("finished_at",), f"{self.finished_at} is before created_at "
                        f"{self.created_at}")
        if self.rows and all(r["value"] == 0 for r in self.rows):
            raise _fail(("rows",), "every error value is 0: no depth-completion model predicts "
                        "every pixel of every evaluation image exactly")
        cells: dict[tuple[int, int, str], int] = {}
        for i, r in enumerate(self.rows):
            cells.setdefault((r["stage"], r["eval_index"], r["metric"]), i)
        for (k, j, metric), i in cells.items():
            for low, high in _BOUNDS:
                if metric != high or (k, j, low) not in cells:
                    continue
                lower = self.rows[cells[(k, j, low)]]["value"]
                upper = self.rows[i]["value"]
                if upper < lower * (1 - ROUNDING):
                    raise _fail(("rows", i, "value"), f"{high} {upper!r} of a_{j}^{k} is below "
                                f"its {low} {lower!r} (a root mean square is never below the "
                                "mean absolute value)")
                if upper > 0 and lower == 0:
                    raise _fail(("rows", i, "value"), f"{high} {upper!r} of a_{j}^{k} with a "
                                f"{low} of 0 (errors of 0 have a root mean square of 0)")
        return self


class BundleModel(_Strict):
    """The whole bundle (format in :mod:`uncle_bench.results.bundle`)."""

    format: str
    format_version: int
    harness_version: Name
    protocol_version: Name
    plugin: PluginBlock
    requested: Requested
    runs: list[RunRecord]
    content_hash: Hex64


# --------------------------------------------------------------------------------------------
# Validation errors as one line
# --------------------------------------------------------------------------------------------

_MESSAGES = {
    "missing": "missing",
    "extra_forbidden": "unknown key",
    "int_type": "expected an integer",
    "float_type": "expected a number",
    "string_type": "expected a string",
    "bool_type": "expected true or false",
    "list_type": "expected a list",
    "dict_type": "expected an object",
    "model_type": "expected an object",
    "model_attributes_type": "expected an object",
    "greater_than_equal": "must be >= {ge}",
    "greater_than": "must be > {gt}",
    "less_than_equal": "must be <= {le}",
    "less_than": "must be < {lt}",
    "too_short": "needs at least {min_length} item(s)",
    "too_long": "has more than {max_length} items",
    "string_too_short": "must not be empty",
    "string_too_long": "longer than {max_length} characters",
    "literal_error": "must be {expected}",
    "string_pattern_mismatch": "must be {pattern}",
}


def _one_line(error: Any) -> SchemaError:
    ctx = error.get("ctx") or {}
    where = json_path(tuple(error["loc"]) + tuple(ctx.get("at", ())))
    kind = error["type"]
    if kind == "bundle_value":
        return SchemaError(where, ctx["message"])
    if kind == "string_pattern_mismatch":
        ctx = {"pattern": _PATTERNS.get(ctx.get("pattern"), ctx.get("pattern"))}
    what = _MESSAGES.get(kind, error["msg"]).format(**{k: _num(v) for k, v in ctx.items()})
    if kind not in ("missing", "extra_forbidden"):
        what += f" (got {_shown(error['input'])})"
    return SchemaError(where, what)


def _num(value: Any) -> Any:
    return int(value) if isinstance(value, float) and value.is_integer() and abs(value) < 1e15 \
        else value


def check_bundle(payload: Any) -> BundleModel:
    """Validate ``payload`` (a parsed bundle that passed :func:`check_json`) against
    :class:`BundleModel`; raises :class:`SchemaError` with the first problem."""
    try:
        return BundleModel.model_validate(payload)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        first = _one_line(errors[0])
        if len(errors) > 1:
            raise SchemaError(first.where, f"{first.what} (and {len(errors) - 1} more "
                              "problem(s))") from None
        raise first from None
