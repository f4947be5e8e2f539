"""The static leaderboard's templates and assets, shipped as package data
(``uncle_bench_leaderboard`` in the wheel; ``leaderboard/`` in the source tree).

Read them through :func:`resource`, never through a path relative to the source checkout, so an
installed wheel finds them too.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable

__all__ = ["resource", "templates"]


def resource(*parts: str) -> Traversable:
    """A file or folder of this package, e.g. ``resource("templates", "run.html.j2")``."""
    node = resources.files(__name__)
    for part in parts:
        node = node / part
    return node


def templates() -> Traversable:
    """The folder of the jinja2 templates."""
    return resource("templates")
