"""Built-in models: the paper's VOICED, FusionNet and KBNet, and the CPU-sized scaffold-unet."""

from uncle_bench.plugins import hookimpl

from .scaffold_unet import build_scaffold_unet


@hookimpl
def uncle_bench_register_models(register):
    register(
        "scaffold-unet",
        build_scaffold_unet,
        description="small two-branch U-Net, log residual over a linear scaffold (CPU default)",
    )
