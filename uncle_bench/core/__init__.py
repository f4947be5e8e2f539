"""The lowest layer: interfaces, samples, options, checkpoint format, registries, plugin loading.

Imports nothing else of uncle-bench (``uncle_bench.core`` is the bottom of the layer contract in
``pyproject.toml``).
"""
