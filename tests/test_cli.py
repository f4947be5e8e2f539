"""The command line: names, plugins, run, report, info (on in-test plugins installed as dists)."""

import csv
import io
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from uncle_bench.cli import app
from uncle_bench.core import loader as plugins_module
from uncle_bench.core.loader import get_registry

runner = CliRunner()

#: every dataset the installed plugins register (the live registry, not a hard-coded list)
DATASETS = get_registry().names("datasets")

TINY_MODEL = """
from typing import Literal

import torch
from pydantic import Field
from torch import nn

from uncle_bench import hookimpl
from uncle_bench.api import DepthModel, Options


class TinyOptions(Options):
    width: int = Field(4, description="channels of the only layer")
    head: Literal["a", "b"] = "a"


class Tiny(DepthModel):
    name = "tiny"

    def __init__(self, setting, width=4, head="a"):
        super().__init__(setting, 0.1, 10.0)
        self.depth_net = nn.Conv2d(3, width, 1)
        self.pose_net = nn.Linear(1, 1)

    def forward_depth(self, image, sparse_depth, validity, intrinsics):
        return self.depth_net(image)[:, :1]

    def forward_pose(self, image_t, image_tau):
        return torch.eye(4).expand(image_t.shape[0], 4, 4)


def build_tiny(setting, **options):
    return Tiny(setting, **TinyOptions(**options).model_dump())


build_tiny.Options = TinyOptions


@hookimpl
def uncle_bench_register_models(register):
    register("tiny", build_tiny, "a one-layer test model")
    register("tiny-plain", lambda setting: Tiny(setting))
"""

@pytest.fixture
def cli_registry(install_fake_plugin, monkeypatch):
    source = (Path(__file__).parent / "fake_datasets.py").read_text()
    install_fake_plugin("fake-datasets", "0.0.1", "fake_datasets_dist", source)
    monkeypatch.setattr(plugins_module, "_DEFAULT", None)
    yield
    plugins_module._DEFAULT = None


def invoke(*args):
    result = runner.invoke(app, list(args), catch_exceptions=False)
    return result


def test_ls_prints_one_name_per_line(cli_registry):
    out = invoke("ls", "strategies")
    assert out.exit_code == 0
    assert "finetune" in out.stdout.splitlines()
    seqs = invoke("ls", "sequences").stdout.splitlines()
    assert "synthetic-nyu_v2-scannet-void" in seqs and "fake-abc" in seqs
    bad = invoke("ls", "modles")
    assert bad.exit_code == 2 and "unknown kind 'modles'" in bad.stderr


def test_plugins_lists_distribution_version_and_registrations(cli_registry):
    out = invoke("plugins").stdout
    assert "uncle-bench" in out and "fake-datasets 0.0.1" in out
    assert "datasets: fake-a, fake-b, fake-c" in out


@pytest.mark.slow
def test_run_then_report(cli_registry, tmp_path):
    db = str(tmp_path / "r.sqlite")
    out = invoke("run", "--model", "scaffold-unet", "--strategy", "finetune", "--sequence", "fake-abc",
                 "--preset", "smoke", "--db", db, "--workdir", str(tmp_path / "w"), "--quiet")
    assert out.exit_code == 0, out.stdout + out.stderr
    assert "MAE (mm), a_j^k" in out.stdout and "avg forgetting %" in out.stdout
    rep = invoke("report", "--db", db, "--format", "csv")
    rows = list(csv.DictReader(io.StringIO(rep.stdout)))
    assert list(rows[0]) == ["run_id", "model", "strategy", "sequence", "seed", "stage",
                             "train_dataset", "eval_dataset", "metric", "value", "unit", "status"]
    assert {r["status"] for r in rows} == {"complete"}
    assert len([r for r in rows if r["metric"] == "mae" and r["stage"] != "0"]) == 9
    summary = list(csv.DictReader(io.StringIO(invoke("report", "--db", db, "--table", "summary").stdout)))
    assert [r["metric"] for r in summary] == ["mae", "rmse", "imae", "irmse"]
    assert {"average_forgetting_pct", "average_performance", "spto"} <= set(summary[0])
    float(summary[0]["spto"])
    assert summary[0]["status"] == "complete" and summary[0]["missing"] == ""
    seeds = list(csv.DictReader(io.StringIO(invoke("report", "--db", db, "--table", "seeds").stdout)))
    assert [r["seeds"] for r in seeds] == ["1"] * 4


def test_run_errors_are_clear(cli_registry, tmp_path):
    out = invoke("run", "--model", "scaffold-unet", "--sequence", "fake-abc", "--preset", "smoke",
                 "--strategy", "finetuned", "--db", str(tmp_path / "r.sqlite"), "--workdir", str(tmp_path))
    assert out.exit_code == 2 and "Did you mean 'finetune'" in out.stderr
    out = invoke("run", "--model", "scaffold-unet", "--sequence", "fake-abc", "--set", "train.batch_size=0")
    assert out.exit_code == 2 and "train.batch_size" in out.stderr
    out = invoke("report", "--db", str(tmp_path / "missing.sqlite"))
    assert out.exit_code == 2 and "does not exist" in out.stderr


def test_info_strategy_lists_every_hyper_parameter_with_its_default(cli_registry):
    registry = get_registry()
    for name in registry.names("strategies"):
        out = invoke("info", "strategy", name, "--json")
        assert out.exit_code == 0, out.stdout
        data = json.loads(out.stdout)
        fields = registry.strategy(name).Params.model_fields
        assert [p["name"] for p in data["params"]] == list(fields)
        assert data["summary"] == registry.entry("strategies", name).description
    text = invoke("info", "strategy", "ewc").stdout
    assert "strategy.params.lambda_ewc (float, default 1.0)" in text
    assert "strategy.params.fisher_mode ('per_sample' | 'per_batch', default 'per_sample')" in text
    assert "no hyper-parameters" in invoke("info", "strategy", "finetune").stdout
    bad = invoke("info", "strategy", "ewx")
    assert bad.exit_code == 2 and "Did you mean 'ewc'" in bad.stderr
    wrong = invoke("info", "sequence", "x")
    assert wrong.exit_code == 2 and "'model', 'strategy' and 'dataset'" in wrong.stderr
    plural = invoke("info", "datasets", "x")
    assert plural.exit_code == 2 and "Did you mean 'dataset'?" in plural.stderr


@pytest.mark.parametrize("name", DATASETS)
def test_info_dataset_shows_setting_protocol_crop_and_options(name):
    cls = get_registry().dataset(name)
    out = invoke("info", "dataset", name, "--json")
    assert out.exit_code == 0, out.stdout + out.stderr
    data = json.loads(out.stdout)
    assert data["name"] == name and data["setting"] == cls.setting
    protocol = cls.protocol
    assert data["protocol"] == {
        "min_depth": protocol.min_depth,
        "max_depth": protocol.max_depth,
        "crop": None if protocol.crop is None else list(protocol.crop),
    }
    assert data["train_crop"] == (None if cls.train_crop is None else list(cls.train_crop))
    fields = list(cls.Options.model_fields)
    assert [o["name"] for o in data["options"]] == fields
    text = invoke("info", "dataset", name)
    assert text.exit_code == 0, text.stdout + text.stderr
    lines = text.stdout.splitlines()
    assert lines[0].startswith(f"{name}: ")
    assert f"  setting: {cls.setting}" in lines
    assert any(line.startswith(f"  protocol: min_depth {protocol.min_depth} m, max_depth "
                               f"{protocol.max_depth} m") for line in lines)
    crop = "none (full frame)" if cls.train_crop is None else "{}x{}".format(*cls.train_crop)
    assert f"  train_crop: {crop}" in lines
    for p in data["options"]:
        assert any(line.startswith(f"    data.datasets.{name}.options.{p['name']} ({p['type']}, ")
                   for line in lines)
    if not fields:
        assert any(line.startswith("  options: ") for line in lines)


def test_info_dataset_without_declared_options_accepts_any_key(cli_registry):
    text = invoke("info", "dataset", "fake-a")
    assert text.exit_code == 0, text.stderr
    assert "  setting: indoor" in text.stdout
    assert "  protocol: min_depth 0.2 m, max_depth 5.0 m, crop none (full frame)" in text.stdout
    assert "  options: not declared (any key accepted)" in text.stdout
    data = json.loads(invoke("info", "dataset", "fake-a", "--json").stdout)
    assert data["options"] == [] and data["any_option_accepted"] is True
    assert data["protocol"] == {"min_depth": 0.2, "max_depth": 5.0, "crop": None}
    bad = invoke("info", "dataset", "fake-x")
    assert bad.exit_code == 2 and "unknown dataset 'fake-x'" in bad.stderr
    assert "Did you mean" in bad.stderr


@pytest.fixture
def tiny_model_registry(install_fake_plugin, monkeypatch):
    install_fake_plugin("tiny-model", "0.1", "tiny_model_dist", TINY_MODEL)
    monkeypatch.setattr(plugins_module, "_DEFAULT", None)
    yield
    plugins_module._DEFAULT = None


def test_info_model_lists_the_factory_options(tiny_model_registry):
    text = invoke("info", "model", "tiny")
    assert text.exit_code == 0, text.stdout + text.stderr
    lines = text.stdout.splitlines()
    assert "depth_parameters: 16" in lines and "model.options:" in lines
    i = lines.index("  model.options.width (int, default 4)")
    assert lines[i + 1] == "      channels of the only layer"
    assert "  model.options.head ('a' | 'b', default 'a')" in lines
    data = json.loads(invoke("info", "model", "tiny", "--json").stdout)
    assert [o["name"] for o in data["option_fields"]] == ["width", "head"]
    assert data["option_fields"][0]["default"] == 4 and data["depth_parameters"] == 16
    # a factory without ``Options``: the parameter counts only
    plain = invoke("info", "model", "tiny-plain")
    assert plain.exit_code == 0 and "model.options" not in plain.stdout
    assert "option_fields" not in json.loads(invoke("info", "model", "tiny-plain", "--json").stdout)
