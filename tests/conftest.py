"""Shared fixtures: fake third-party distributions on sys.path, a small run configuration."""

from __future__ import annotations

import importlib
import sys
import textwrap
from pathlib import Path

import pytest


@pytest.fixture
def install_fake_plugin(tmp_path, monkeypatch):
    """Write a module plus a ``*.dist-info`` with an ``uncle_bench`` entry point onto sys.path:
    exactly what ``pip install`` of a third-party plugin leaves behind."""

    created: list[str] = []

    def install(dist: str, version: str, module: str, source: str, entry_name: str | None = None):
        root = tmp_path / f"site-{dist}"
        root.mkdir()
        (root / f"{module}.py").write_text(textwrap.dedent(source))
        info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
        (info / "entry_points.txt").write_text(
            f"[uncle_bench]\n{entry_name or module} = {module}\n"
        )
        monkeypatch.syspath_prepend(str(root))
        importlib.invalidate_caches()
        created.append(module)
        return root

    yield install
    for module in created:
        sys.modules.pop(module, None)


@pytest.fixture
def repo_root() -> Path:
    return Path(__file__).resolve().parents[1]
