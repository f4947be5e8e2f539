"""The command line: names, plugins, run, report (on an in-test dataset plugin installed as a dist)."""

import csv
import io
from pathlib import Path

import pytest
from typer.testing import CliRunner

from uncle_bench.cli import app
from uncle_bench.core import loader as plugins_module

runner = CliRunner()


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


def test_run_then_report(cli_registry, tmp_path):
    db = str(tmp_path / "r.sqlite")
    out = invoke("run", "--model", "scaffold-unet", "--strategy", "finetune", "--sequence", "fake-abc",
                 "--preset", "smoke", "--db", db, "--workdir", str(tmp_path / "w"), "--quiet")
    assert out.exit_code == 0, out.stdout + out.stderr
    assert "MAE (mm), a_j^k" in out.stdout and "avg forgetting %" in out.stdout
    rep = invoke("report", "--db", db, "--format", "csv")
    rows = list(csv.DictReader(io.StringIO(rep.stdout)))
    assert list(rows[0]) == ["run_id", "model", "strategy", "sequence", "seed", "stage",
                             "train_dataset", "eval_dataset", "metric", "value", "unit"]
    assert len([r for r in rows if r["metric"] == "mae" and r["stage"] != "0"]) == 9
    summary = list(csv.DictReader(io.StringIO(invoke("report", "--db", db, "--table", "summary").stdout)))
    assert [r["metric"] for r in summary] == ["mae", "rmse", "imae", "irmse"]
    assert {"average_forgetting_pct", "average_performance", "spto"} <= set(summary[0])
    float(summary[0]["spto"])


def test_run_errors_are_clear(cli_registry, tmp_path):
    out = invoke("run", "--model", "scaffold-unet", "--sequence", "fake-abc", "--preset", "smoke",
                 "--strategy", "finetuned", "--db", str(tmp_path / "r.sqlite"), "--workdir", str(tmp_path))
    assert out.exit_code == 2 and "Did you mean 'finetune'" in out.stderr
    out = invoke("run", "--model", "scaffold-unet", "--sequence", "fake-abc", "--set", "train.batch_size=0")
    assert out.exit_code == 2 and "train.batch_size" in out.stderr
    out = invoke("report", "--db", str(tmp_path / "missing.sqlite"))
    assert out.exit_code == 2 and "does not exist" in out.stderr


def test_info_strategy_lists_every_hyper_parameter_with_its_default(cli_registry):
    import json

    from uncle_bench.plugins import get_registry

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
    assert wrong.exit_code == 2 and "'model' and 'strategy'" in wrong.stderr
