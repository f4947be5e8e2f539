"""Built-in models: the paper's VOICED, FusionNet and KBNet, and the CPU-sized scaffold-unet.

Each factory is called as ``factory(setting, **options)``; ``setting`` (``"indoor"`` or
``"outdoor"``) picks the configuration (:mod:`.settings`); the options are validated by the
pydantic class the factory declares as its ``Options`` attribute (an ``uncle_bench.api.Options``).
Official checkpoints: :mod:`.official_import`, with each model's ``official_layout``.
"""

from uncle_bench.api import hookimpl

from .commands import COMMANDS
from .fusionnet import build_fusionnet
from .kbnet import build_kbnet
from .scaffold_unet import build_scaffold_unet
from .voiced import build_voiced


@hookimpl
def uncle_bench_register_models(register):
    register(
        "scaffold-unet",
        build_scaffold_unet,
        description="small two-branch U-Net, log residual over a linear scaffold (CPU default)",
    )
    register(
        "voiced",
        build_voiced,
        description="VOICED: Delaunay scaffold + two VGG11 encoders, inverse-depth output (10.04M)",
    )
    register(
        "fusionnet",
        build_fusionnet,
        description="FusionNet: frozen ScaffNet prior, VGG8 encoders, alpha*prior+beta (6.75M + 2.87M)",
    )
    register(
        "kbnet",
        build_kbnet,
        description="KBNet: sparse-to-dense pool, calibrated backprojection layers (6.96M)",
    )


@hookimpl
def uncle_bench_register_commands(register):
    for name, function, description in COMMANDS:
        register(name, function, description)
