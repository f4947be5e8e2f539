"""One validation path for every plugin's options: pydantic models.

A strategy's hyper-parameters (``strategy.params``), a model factory's options
(``model.options``) and a dataset adapter's options (``data.datasets.NAME.options``) are each a
subclass of :class:`Options`. Unknown keys are rejected, :meth:`Options.describe` lists the fields
for ``uncle-bench info``, and :func:`parse_options` turns a pydantic error into one line per field
that names the config path, e.g. ``strategy.params.lambda_ewc: Input should be a valid number
(got 'abc')``.
"""

from __future__ import annotations

import types
import typing
from typing import Any, Mapping, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

__all__ = ["Options", "OptionsError", "parse_options", "validation_lines", "describe_options"]


class OptionsError(ValueError):
    """Options that do not validate; the message names the plugin and every bad field."""


def _type_name(annotation: Any) -> str:
    """``int``, ``int | None``, ``'add' | 'split'`` (a ``Literal`` lists its choices)."""
    if typing.get_origin(annotation) is typing.Annotated:  # StrictInt, constrained types
        return _type_name(typing.get_args(annotation)[0])
    if typing.get_origin(annotation) is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    if annotation is type(None):
        return "None"
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def describe_options(cls: type[BaseModel]) -> list[dict[str, Any]]:
    """One ``{"name", "type", "default", "required", "description"}`` per field of ``cls``, in
    declaration order."""
    out = []
    for name, info in cls.model_fields.items():
        default = None if info.is_required() else info.get_default(call_default_factory=True)
        out.append(
            {
                "name": name,
                "type": _type_name(info.annotation),
                "default": default,
                "required": info.is_required(),
                "description": info.description or "",
            }
        )
    return out


class Options(BaseModel):
    """Base class of a plugin's options (unknown keys are rejected)."""

    model_config = ConfigDict(extra="forbid")

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """One ``{"name", "type", "default", "required", "description"}`` per option, in
        declaration order (what ``uncle-bench info`` prints)."""
        return describe_options(cls)


def validation_lines(exc: ValidationError, prefix: str = "") -> list[str]:
    """One ``"  field: message (got value)"`` line per error of ``exc``; ``prefix`` (such as
    ``"strategy.params"``) is put in front of each field path."""
    lines = []
    for err in exc.errors():
        field = ".".join([prefix] * bool(prefix) + [str(p) for p in err["loc"]]) or "(top level)"
        got = err.get("input")
        got_text = "" if isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"  {field}: {err['msg']}{got_text}")
    return lines


OptionsT = TypeVar("OptionsT", bound=BaseModel)


def parse_options(
    cls: type[OptionsT], values: Mapping[str, Any] | None, *, kind: str, name: str, field: str
) -> OptionsT:
    """Validate ``values`` with ``cls``.

    :param kind: ``"model"``, ``"strategy"`` or ``"dataset"`` (for the message).
    :param name: the registered name.
    :param field: the config path of the options, e.g. ``"strategy.params"``.
    :raises OptionsError: ``kind 'name': invalid field:`` and one line per bad field.
    """
    try:
        return cls(**dict(values or {}))
    except ValidationError as exc:
        lines = validation_lines(exc, field)
        raise OptionsError("\n".join([f"{kind} {name!r}: invalid {field}:", *lines])) from None


# --------------------------------------------------------------------------------------------
# Values per model setting (``loss.per_setting``, ``train.per_setting``)
# --------------------------------------------------------------------------------------------

ModelT = TypeVar("ModelT", bound=BaseModel)


def for_setting(obj: ModelT, setting: str | None) -> ModelT:
    """``obj`` with ``obj.per_setting[setting]`` applied: a new, validated model of the same
    class whose named fields take the entry's values and whose ``per_setting`` is empty;
    ``obj`` itself when there is no entry (or ``setting`` is ``None``)."""
    values = obj.per_setting.get(setting) if setting is not None else None
    if not values:
        return obj
    base = obj.model_dump()
    base.pop("per_setting", None)
    return type(obj)(**{**base, **values})


def check_per_setting(obj: BaseModel) -> None:
    """Raise ``ValueError`` naming ``per_setting.<setting>`` and the field when an entry of
    ``obj.per_setting`` holds ``per_setting`` itself or a value its class refuses."""
    for setting, values in obj.per_setting.items():
        if "per_setting" in values:
            raise ValueError(f"per_setting.{setting} cannot hold per_setting")
        try:
            for_setting(obj, setting)
        except ValidationError as exc:
            lines = "; ".join(line.strip() for line in validation_lines(exc))
            raise ValueError(f"per_setting.{setting}: {lines}") from None
