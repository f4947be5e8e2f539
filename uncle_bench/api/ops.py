"""Building blocks for model plugins: reprojection geometry, the unsupervised loss terms, the
piecewise-linear scaffold and the ``posenet`` pose network. Part of the public API
(:data:`uncle_bench.api.API_VERSION`)."""

from uncle_bench.ops.geometry import (
    axis_angle_to_matrix,
    backproject,
    euler_to_matrix,
    invert_pose,
    pixel_grid,
    pose_from_axis_angle,
    pose_from_euler,
    pose_from_vector,
    project,
    transform_points,
    warp,
)
from uncle_bench.ops.host import host_value, host_values_replayed
from uncle_bench.ops.losses import (
    UNIFIED,
    LossVariant,
    LossWeights,
    color_loss,
    remove_outliers,
    resolve_loss_variant,
    smoothness_loss,
    sparse_depth_loss,
    ssim,
    structure_loss,
    unsupervised_loss,
)
from uncle_bench.ops.pose import PoseNet
from uncle_bench.ops.scaffold import ScaffoldCache, linear_interpolate, scaffold_batch

__all__ = [
    "axis_angle_to_matrix",
    "backproject",
    "euler_to_matrix",
    "invert_pose",
    "pixel_grid",
    "pose_from_axis_angle",
    "pose_from_euler",
    "pose_from_vector",
    "project",
    "transform_points",
    "warp",
    "LossWeights",
    "LossVariant",
    "UNIFIED",
    "resolve_loss_variant",
    "color_loss",
    "remove_outliers",
    "smoothness_loss",
    "sparse_depth_loss",
    "ssim",
    "structure_loss",
    "unsupervised_loss",
    "PoseNet",
    "host_value",
    "host_values_replayed",
    "linear_interpolate",
    "scaffold_batch",
    "ScaffoldCache",
]
