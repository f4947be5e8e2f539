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

Execution paths (:class:`Paths`, the ``paths`` option of every paper model): which kernels each
phase computes with. ``"exact"`` is the stock PyTorch path, the official code's function bit for
bit (an imported official checkpoint evaluates as the official code does); ``"fast"`` is the
faster kernels of :mod:`.kernels`, equal to the exact path to float32 rounding. Defaults:
training (the module in training mode) ``fast``, evaluation and ``predict`` (eval mode: every
``torch.no_grad`` evaluation, the Fisher pass) ``exact``. The module's mode picks the phase
(``model.train()`` / ``model.eval()``), so no caller passes it. Force either with
``--set model.options.paths.train=exact`` (or ``.eval=fast``). The resolved paths enter every
result's identity (:attr:`ModelOptions.identity_fields`, read by the harness's config hash and
stage keys, ``uncle_bench/engine/model_identity.py``), so a result trained on one path is never
reused for, or averaged with, one trained on the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Mapping, TypeVar

from pydantic import Field, computed_field, model_validator

from uncle_bench.api import Options, OptionsError
from uncle_bench.api import parse_options as parse_plugin_options

__all__ = [
    "IMAGE_FILTERS",
    "DEPTH_FILTERS",
    "SettingConfig",
    "SETTINGS",
    "setting_config",
    "PathName",
    "Paths",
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


PathName = Literal["fast", "exact"]
#: bumped whenever the fast kernels change their arithmetic (:attr:`Paths.fast_kernels`)
FAST_KERNELS_REVISION = 3


class Paths(Options):
    """Which kernels each phase computes with (module docstring)."""

    train: PathName = Field(
        default="fast", description="training (training mode): 'fast' kernels or the 'exact' path")
    eval: PathName = Field(
        default="exact",
        description="evaluation and predict (eval mode): the 'exact' path or the 'fast' kernels")

    def fast(self, training: bool) -> bool:
        """Whether the phase of a module in mode ``training`` takes the fast kernels."""
        return (self.train if training else self.eval) == "fast"

    @model_validator(mode="before")
    @classmethod
    def _revision(cls, data: Any) -> Any:
        # a dumped Paths carries fast_kernels: accept this version's, refuse another's
        if isinstance(data, Mapping) and "fast_kernels" in data:
            data = dict(data)
            revision = data.pop("fast_kernels")
            if revision != FAST_KERNELS_REVISION:
                raise ValueError(
                    f"fast_kernels: these options were written by fast kernels revision "
                    f"{revision!r}; this version has revision {FAST_KERNELS_REVISION} (its "
                    "training numbers differ at float rounding)")
        return data

    @computed_field  # type: ignore[prop-decorator]
    @property
    def fast_kernels(self) -> int:
        """The revision of the fast kernels' arithmetic (read-only). It is in every result's
        identity, so a result of another revision is never reused for, or averaged with, one of
        this revision."""
        return FAST_KERNELS_REVISION


class ModelOptions(Options):
    """Options every paper model accepts (unknown keys are rejected); each factory declares its
    subclass as its ``Options`` attribute (``build_kbnet.Options``), which the runner validates
    ``model.options`` with before calling the factory."""

    #: fields whose resolved values (defaults included) enter every result's identity
    identity_fields: ClassVar[tuple[str, ...]] = ("paths",)

    min_depth: float | None = Field(default=None, gt=0, description="override the setting's d_min")
    max_depth: float | None = Field(default=None, gt=0, description="override the setting's d_max")
    paths: Paths = Field(
        default_factory=Paths,
        description="kernels per phase: {train: fast | exact, eval: exact | fast} (module "
        "docstring of settings.py)",
    )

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

