"""uncle-bench: the reference harness for unsupervised continual learning of depth completion."""

__version__ = "0.1.0"

from uncle_bench.plugins import hookimpl  # noqa: E402

__all__ = ["__version__", "hookimpl"]
