"""scripts/setup.sh picks where torch comes from: an installed torch is kept,
``UNCLE_BENCH_TORCH_INDEX`` overrides, a visible NVIDIA GPU or a non-Linux system keeps pip's
configured sources, a local source that already offers the CPU build keeps them too, and anything
else takes PyTorch's CPU index. The script runs for real against stand-ins for the venv's
``python``/``pip``, ``nvidia-smi`` and ``uname`` that record what they were asked."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

CPU_INDEX = "https://download.pytorch.org/whl/cpu"
PYPI_LISTING = "torch (2.16.0)\nAvailable versions: 2.16.0, 2.13.0, 2.12.1"
LOCAL_LISTING = "torch (2.16.0)\nAvailable versions: 2.16.0, 2.13.0+cpu, 2.13.0, 2.12.1"


def _stub(path: Path, body: str) -> None:
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(0o755)


@pytest.fixture
def setup_sh(tmp_path, repo_root):
    """Run a copy of scripts/setup.sh in a folder whose .venv holds stand-ins; returns
    ``run(**env) -> (the pip calls, stdout)``."""
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    shutil.copy2(repo_root / "scripts" / "setup.sh", repo / "scripts" / "setup.sh")
    venv_bin, stubs, log = repo / ".venv" / "bin", tmp_path / "stubs", tmp_path / "pip.log"
    venv_bin.mkdir(parents=True)
    stubs.mkdir()
    _stub(venv_bin / "python",
          'if [ "$1" = -c ] && [ "$2" = "import torch" ]; then exit "${FAKE_TORCH_RC:-1}"; fi\n')
    _stub(venv_bin / "pip", f'echo "$*" >> {log}\n'
          'if [ "$1 $2 $3" = "index versions torch" ]; then\n'
          '  [ -n "${FAKE_INDEX_FAILS:-}" ] && exit 1\n'
          '  printf "%s\\n" "$FAKE_LISTING"\nfi\n')
    _stub(stubs / "nvidia-smi", 'exit "${FAKE_GPU_RC:-6}"\n')  # 6: "No devices were found"
    _stub(stubs / "uname", 'echo "${FAKE_UNAME:-Linux}"\n')

    def run(**env: str) -> tuple[list[str], str]:
        log.unlink(missing_ok=True)
        clean = {k: v for k, v in os.environ.items()
                 if k not in ("UNCLE_BENCH_TORCH_INDEX", "UNCLE_BENCH_TORCH")}
        clean["PATH"] = f"{stubs}{os.pathsep}{clean['PATH']}"
        done = subprocess.run(["bash", str(repo / "scripts" / "setup.sh")], env={**clean, **env},
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        calls = log.read_text().splitlines() if log.exists() else []
        return calls, done.stdout

    return run


EDITABLE = "install --quiet -e .[test]"


def test_the_cpu_index_is_used_exactly_on_linux_without_a_gpu_when_only_cuda_is_offered(setup_sh):
    calls, out = setup_sh(FAKE_LISTING=PYPI_LISTING)
    assert calls == ["index versions torch",
                     f"install --quiet --index-url {CPU_INDEX} torch==2.13.0", EDITABLE]
    assert f"installing torch==2.13.0 from {CPU_INDEX}" in out
    calls, _ = setup_sh(FAKE_INDEX_FAILS="1")  # the listing cannot be read: the CPU index too
    assert calls[1] == f"install --quiet --index-url {CPU_INDEX} torch==2.13.0"
    # a visible GPU or another system: pip's sources, without asking; an installed torch: kept
    for env in ({"FAKE_GPU_RC": "0"}, {"FAKE_UNAME": "Darwin"}):
        assert setup_sh(FAKE_LISTING=PYPI_LISTING, **env)[0] == [
            "install --quiet torch==2.13.0", EDITABLE], env
    assert setup_sh(FAKE_TORCH_RC="0", FAKE_LISTING=PYPI_LISTING)[0] == [EDITABLE]


def test_when_the_configured_sources_list_the_cpu_build_they_are_used_as_today(setup_sh):
    calls, out = setup_sh(FAKE_LISTING=LOCAL_LISTING)
    assert calls == ["index versions torch", "install --quiet torch==2.13.0", EDITABLE]
    assert "from pip's configured sources" in out
    assert setup_sh(FAKE_LISTING=LOCAL_LISTING, UNCLE_BENCH_TORCH="2.12.1")[0][1] == \
        f"install --quiet --index-url {CPU_INDEX} torch==2.12.1"  # no 2.12.1+cpu listed


def test_the_environment_variables_set_the_index_and_the_version(setup_sh):
    calls, _ = setup_sh(FAKE_LISTING=LOCAL_LISTING, FAKE_GPU_RC="0",
                        UNCLE_BENCH_TORCH_INDEX="https://download.pytorch.org/whl/cu126",
                        UNCLE_BENCH_TORCH="2.12.1")
    assert calls == ["install --quiet --index-url https://download.pytorch.org/whl/cu126 "
                     "torch==2.12.1", EDITABLE]
