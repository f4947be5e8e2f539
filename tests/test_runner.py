"""The runner end to end on an in-test dataset plugin: rows, provenance, determinism, resume."""

import numpy as np
import pytest
import torch

import fake_datasets
from helpers import crash_in_stage
from uncle_bench.engine.config import ConfigError, build_config
from uncle_bench.engine.runner import resume_run, run_sequence
from uncle_bench.plugins import PluginSource, load_registry
from uncle_bench.results.store import ResultStore


@pytest.fixture
def registry():
    return load_registry(extra_plugins=[(fake_datasets, PluginSource("fake-datasets", "0.0", "fake"))])


def smoke(**extra):
    return build_config(preset="smoke", overrides={"model": "scaffold-unet", "sequence": "fake-abc", **extra})


def test_run_writes_every_a_jk_with_provenance(tmp_path, registry):
    db = str(tmp_path / "r.sqlite")
    result = run_sequence(smoke(), db_url=db, workdir=tmp_path / "w", registry=registry)
    store = ResultStore(db)
    rows = store.long_rows(result.run_id)
    trained = [r for r in rows if r["stage"] >= 1]
    for metric in ("mae", "rmse", "imae", "irmse"):
        assert len([r for r in trained if r["metric"] == metric]) == 9  # 3 stages x 3 datasets
    assert len([r for r in rows if r["stage"] == 0]) == 12  # untrained reference
    assert {r["unit"] for r in rows if r["metric"] == "mae"} == {"mm"}
    assert {r["unit"] for r in rows if r["metric"] == "irmse"} == {"1/km"}
    run = store.runs()[0]
    assert run["status"] == "complete" and run["torch_version"] == torch.__version__
    assert run["config_hash"] == smoke().hash()
    assert {p["name"] for p in run["plugins"]} == {"scaffold-unet", "finetune", "fake-a", "fake-b", "fake-c"}
    assert {p["distribution"] for p in run["plugins"] if p["kind"] == "datasets"} == {"fake-datasets"}
    stages = store.stages(result.run_id)
    assert [s["stage"] for s in stages] == [0, 1, 2, 3]
    assert len({s["stage_key"] for s in stages}) == 4
    assert all(s["steps"] == 6 for s in stages[1:])
    assert result.matrices["mae"].shape == (4, 3)
    assert not np.isnan(result.matrices["mae"]).any()
    assert set(result.summary["mae"]) == {"average_forgetting_pct", "average_performance", "spto"}


@pytest.mark.slow
def test_same_seed_same_numbers_other_seed_other_numbers(tmp_path, registry):
    a = run_sequence(smoke(), db_url=str(tmp_path / "a.sqlite"), workdir=tmp_path / "w", registry=registry)
    b = run_sequence(smoke(), db_url=str(tmp_path / "b.sqlite"), workdir=tmp_path / "w", registry=registry)
    c = run_sequence(smoke(seed=1), db_url=str(tmp_path / "c.sqlite"), workdir=tmp_path / "w", registry=registry)
    for metric in a.matrices:
        np.testing.assert_array_equal(a.matrices[metric], b.matrices[metric])
    assert not np.array_equal(a.matrices["mae"][1:], c.matrices["mae"][1:])
    assert a.stage_keys == b.stage_keys != c.stage_keys


def test_train_per_setting_applies_to_the_models_setting_only(tmp_path, registry):
    short = {"schedule": [{"lr": 1e-3, "until": 3}]}
    plain = run_sequence(smoke(), db_url=str(tmp_path / "a.sqlite"), workdir=tmp_path / "w",
                         registry=registry)
    # the fake datasets are indoor: an outdoor entry changes no number, an indoor one the steps
    outdoor = run_sequence(smoke(train={"per_setting": {"outdoor": short}}),
                           db_url=str(tmp_path / "b.sqlite"), workdir=tmp_path / "w", registry=registry)
    indoor = run_sequence(smoke(train={"per_setting": {"indoor": short}}),
                          db_url=str(tmp_path / "c.sqlite"), workdir=tmp_path / "w", registry=registry)
    for metric in plain.matrices:
        np.testing.assert_array_equal(plain.matrices[metric], outdoor.matrices[metric])
    assert [s["steps"] for s in ResultStore(str(tmp_path / "b.sqlite")).stages(outdoor.run_id)[1:]] == [6] * 3
    assert [s["steps"] for s in ResultStore(str(tmp_path / "c.sqlite")).stages(indoor.run_id)[1:]] == [3] * 3
    assert not np.array_equal(plain.matrices["mae"][1:], indoor.matrices["mae"][1:])
    # an entry is part of the identity, so no stage result is shared with the plain run
    assert not set(plain.stage_keys) & set(outdoor.stage_keys)


def test_train_per_setting_values_are_validated_and_empty_serialises_as_before():
    base = smoke()
    assert "per_setting" not in base.identity()["train"]
    assert smoke(train={"per_setting": {}}).hash() == base.hash()
    with pytest.raises(ConfigError, match=r"per_setting\.outdoor: batch_size"):
        smoke(train={"per_setting": {"outdoor": {"batch_size": 0}}})
    with pytest.raises(ConfigError, match=r"per_setting\.indoor: bogus"):
        smoke(train={"per_setting": {"indoor": {"bogus": 1}}})
    with pytest.raises(ConfigError, match="per_setting"):
        smoke(train={"per_setting": {"underwater": {"batch_size": 2}}})
    with pytest.raises(ConfigError, match=r"train\.per_setting\.outdoor\.crop must be at least 8x8"):
        smoke(train={"per_setting": {"outdoor": {"crop": [4, 64]}}})
    # checkpoint_every is not part of a result's identity, in an entry either
    a = smoke(train={"per_setting": {"outdoor": {"checkpoint_every": 3, "batch_size": 2}}})
    b = smoke(train={"per_setting": {"outdoor": {"checkpoint_every": 5, "batch_size": 2}}})
    assert a.hash() == b.hash()


def test_crash_keeps_finished_stages_and_resume_matches_an_uninterrupted_run(tmp_path, registry, monkeypatch):
    reference = run_sequence(smoke(), db_url=str(tmp_path / "ref.sqlite"), workdir=tmp_path / "w", registry=registry)

    db = str(tmp_path / "r.sqlite")
    with crash_in_stage(monkeypatch, 3), pytest.raises(RuntimeError, match="simulated crash"):
        run_sequence(smoke(), db_url=db, workdir=tmp_path / "w", registry=registry)
    store = ResultStore(db)
    run = store.runs()[0]
    assert run["status"] == "failed"
    assert [s["stage"] for s in store.stages(run["id"])] == [0, 1, 2]  # finished stages kept

    resumed = resume_run(run["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    assert resumed.run_id == run["id"]
    assert ResultStore(db).runs()[0]["status"] == "complete"
    for metric in reference.matrices:
        np.testing.assert_array_equal(resumed.matrices[metric], reference.matrices[metric])
    assert resumed.stage_keys == reference.stage_keys


def test_unknown_names_fail_before_any_training(tmp_path, registry):
    with pytest.raises(KeyError, match="Did you mean 'fake-abc'"):
        run_sequence(smoke(sequence="fake-abd"), db_url=str(tmp_path / "x.sqlite"), workdir=tmp_path, registry=registry)
    with pytest.raises(ValueError, match="strategy 'finetune': invalid strategy.params"):
        run_sequence(smoke(strategy={"name": "finetune", "params": {"lam": 1}}), db_url=str(tmp_path / "x.sqlite"), workdir=tmp_path, registry=registry)


@pytest.mark.parametrize(
    "override, expected",
    [
        ({"strategy": {"name": "ewc", "params": {"lambda_ewc": "abc"}}},
         r"strategy 'ewc': invalid strategy.params:\n  strategy.params.lambda_ewc: Input should be a valid number.*\(got 'abc'\)"),
        ({"strategy": {"name": "replay", "params": {"bufer": 3}}},
         r"strategy 'replay': invalid strategy.params:\n  strategy.params.bufer: Extra inputs are not permitted \(got 3\)"),
        ({"model": {"name": "scaffold-unet", "options": {"widht": 3}}},
         r"model 'scaffold-unet': invalid model.options:\n  model.options.widht: Extra inputs are not permitted \(got 3\)"),
    ],
)
def test_bad_model_options_and_strategy_params_fail_naming_the_field_before_data_is_prepared(
    tmp_path, registry, monkeypatch, override, expected
):
    prepared = []
    monkeypatch.setattr(fake_datasets._Fake, "prepare", lambda self: prepared.append(self.name))
    with pytest.raises(ValueError, match=expected):
        run_sequence(smoke(**override), db_url=str(tmp_path / "x.sqlite"), workdir=tmp_path, registry=registry)
    assert prepared == []
    assert not (tmp_path / "x.sqlite").exists() or ResultStore(str(tmp_path / "x.sqlite")).runs() == []


@pytest.mark.slow
def test_stage_one_can_start_from_a_checkpoint(tmp_path, registry):
    first = run_sequence(smoke(), db_url=str(tmp_path / "a.sqlite"), workdir=tmp_path / "w", registry=registry)
    stored = ResultStore(str(tmp_path / "a.sqlite")).stages(first.run_id)[3]["checkpoint"]
    assert stored == f"runs/{first.run_id}/stage-3.pt"  # relative to the workdir
    cfg = smoke(model={"name": "scaffold-unet", "checkpoint": str(tmp_path / "w" / stored)})
    cont = run_sequence(cfg, db_url=str(tmp_path / "b.sqlite"), workdir=tmp_path / "w", registry=registry)
    # the untrained row of the continued run is the final row of the first run
    np.testing.assert_allclose(cont.matrices["mae"][0], first.matrices["mae"][3], rtol=1e-6)
    with pytest.raises(ValueError, match="expected 'scaffold-unet'"):
        from uncle_bench.core.atomic import atomic_torch_save

        bad = tmp_path / "bad.pt"
        atomic_torch_save({"model": "kbnet", "setting": "indoor", "state_dict": {}}, bad)
        run_sequence(smoke(model={"name": "scaffold-unet", "checkpoint": str(bad)}), db_url=str(tmp_path / "c.sqlite"), workdir=tmp_path / "w", registry=registry)
