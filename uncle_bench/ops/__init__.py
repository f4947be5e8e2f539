"""Tensor operations: reprojection geometry, the unsupervised loss, the scaffold, the pose
network and parameter importance. Plugins reach them through :mod:`uncle_bench.api.ops`."""
