"""The paper's five training sequences, on the real datasets and on their synthetic twins."""

from uncle_bench.api import hookimpl

#: name -> datasets in training order (paper, "Protocol"; the mixed sequence is in its Sup. Mat.)
PAPER_SEQUENCES = {
    "nyu_v2-scannet-void": ["nyu_v2", "scannet", "void"],
    "nyu_v2-void-scannet": ["nyu_v2", "void", "scannet"],
    "kitti-waymo-vkitti": ["kitti", "waymo", "vkitti"],
    "kitti-vkitti-waymo": ["kitti", "vkitti", "waymo"],
    "kitti-nyu_v2-waymo": ["kitti", "nyu_v2", "waymo"],
}


@hookimpl
def uncle_bench_register_sequences(register):
    for name, datasets in PAPER_SEQUENCES.items():
        arrow = " -> ".join(datasets)
        register(name, datasets, f"paper sequence {arrow} (real data)")
        register(
            f"synthetic-{name}",
            [f"synthetic-{d}" for d in datasets],
            f"paper sequence {arrow} on the synthetic twins",
        )
