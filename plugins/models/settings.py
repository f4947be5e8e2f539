"""Indoor and outdoor configurations of the paper models, and option validation.

The configuration is chosen from the ``setting`` argument of a model factory (``"indoor"`` or
``"outdoor"``, the first dataset's :attr:`DatasetAdapter.setting`), **never** from a substring of
a model or dataset name (the official ``model_name`` trap, spec 2.1).

Values (spec 2.1, 2.2, 2.4, 2.5):

===========================  ===================  ========================
                             indoor               outdoor
===========================  ===================  ========================
prediction range (m)         0.1 - 8.0            1.5 - 100.0
KBNet min pools              [15, 17]             [5, 7, 9, 11, 13]
KBNet max pools              [23, 27, 29]         [15, 17]
ScaffNet range (m)           0.1 - 10.0           1.5 - 80.0
===========================  ===================  ========================

Shared architecture constants: image filters ``[48, 96, 192, 384, 384]``, depth filters
``[16, 32, 64, 128, 128]`` in all three networks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, TypeVar

from pydantic import Field, model_validator

from uncle_bench.api import Options, OptionsError
from uncle_bench.api import parse_options as parse_plugin_options

__all__ = [
    "IMAGE_FILTERS",
    "DEPTH_FILTERS",
    "SettingConfig",
    "SETTINGS",
    "setting_config",
    "ModelOptions",
    "OptionsError",
    "parse_options",
]

IMAGE_FILTERS = (48, 96, 192, 384, 384)
DEPTH_FILTERS = (16, 32, 64, 128, 128)


@dataclass(frozen=True)
class SettingConfig:
    setting: str
    min_depth: float
    max_depth: float
    kbnet_min_pool_sizes: tuple[int, ...]
    kbnet_max_pool_sizes: tuple[int, ...]
    scaffnet_min_depth: float
    scaffnet_max_depth: float


SETTINGS: dict[str, SettingConfig] = {
    "indoor": SettingConfig("indoor", 0.1, 8.0, (15, 17), (23, 27, 29), 0.1, 10.0),
    "outdoor": SettingConfig("outdoor", 1.5, 100.0, (5, 7, 9, 11, 13), (15, 17), 1.5, 80.0),
}


def setting_config(setting: str) -> SettingConfig:
    """The configuration of ``setting`` (``"indoor"`` or ``"outdoor"``; anything else raises)."""
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}: expected 'indoor' or 'outdoor'")
    return SETTINGS[setting]


class ModelOptions(Options):
    """Options every paper model accepts (unknown keys are rejected); each factory declares its
    subclass as its ``Options`` attribute (``build_kbnet.Options``), which the runner validates
    ``model.options`` with before calling the factory."""

    min_depth: float | None = Field(default=None, gt=0, description="override the setting's d_min")
    max_depth: float | None = Field(default=None, gt=0, description="override the setting's d_max")

    @model_validator(mode="after")
    def _check_range(self):
        if self.min_depth is not None and self.max_depth is not None:
            if self.min_depth >= self.max_depth:
                raise ValueError(f"min_depth {self.min_depth} must be < max_depth {self.max_depth}")
        return self

    def depth_range(self, config: SettingConfig) -> tuple[float, float]:
        lo = self.min_depth if self.min_depth is not None else config.min_depth
        hi = self.max_depth if self.max_depth is not None else config.max_depth
        if lo >= hi:
            raise ValueError(f"min_depth {lo} must be < max_depth {hi}")
        return float(lo), float(hi)


OptionsT = TypeVar("OptionsT", bound=ModelOptions)


def parse_options(
    model_name: str, cls: type[OptionsT], options: Mapping[str, Any] | None
) -> OptionsT:
    """Validate ``options`` with ``cls`` as the runner does (:func:`uncle_bench.api.parse_options`):
    an :class:`~uncle_bench.api.OptionsError` ``model 'NAME': invalid model.options:`` with one
    ``model.options.FIELD: message`` line per bad field."""
    return parse_plugin_options(cls, options, kind="model", name=model_name, field="model.options")
