"""File helpers for dataset and model plugins: the official on-disk formats (RGB images, depth
PNGs in metres x 256, intrinsics) and atomic writes. Part of the public API
(:data:`uncle_bench.api.API_VERSION`)."""

from uncle_bench.core.atomic import atomic_torch_save, atomic_write_bytes, atomic_write_json
from uncle_bench.core.depth_files import read_image, read_intrinsics, read_sparse_depth, write_depth

__all__ = [
    "atomic_torch_save",
    "atomic_write_bytes",
    "atomic_write_json",
    "read_image",
    "read_intrinsics",
    "read_sparse_depth",
    "write_depth",
]
