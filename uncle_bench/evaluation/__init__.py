"""Evaluation: per-image errors (:mod:`.errors`, torch), the CL metrics of the result matrix
(:mod:`.cl_metrics`), metric specs (:mod:`.specs`) and seed aggregation (:mod:`.aggregate`).

This package imports nothing itself, so ``uncle_bench.evaluation.cl_metrics`` loads without torch.
"""
