"""uncle-bench: the reference harness for unsupervised continual learning of depth completion.

Plugin authors import from :mod:`uncle_bench.api`. ``uncle_bench.hookimpl`` is kept here for
plugins written before the API package existed; it is loaded on first use, so that importing a
torch-free module (``uncle_bench.evaluation.cl_metrics``) does not load torch.
"""

__version__ = "0.1.0"

__all__ = ["__version__", "hookimpl"]


def __getattr__(name: str):
    if name == "hookimpl":
        from uncle_bench.core.loader import hookimpl

        return hookimpl
    raise AttributeError(f"module 'uncle_bench' has no attribute {name!r}")
