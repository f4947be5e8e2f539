"""Typed configuration: presets, files, overrides, and errors that name the field."""

import json

import pytest

from uncle_bench.engine.config import PRESETS, ConfigError, build_config, parse_override


def base(**extra):
    return {"model": {"name": "scaffold-unet"}, "sequence": "synthetic-nyu_v2-scannet-void", **extra}


def test_defaults_are_the_official_cl_scripts():
    cfg = build_config(overrides=base())
    assert cfg.train.batch_size == 4
    assert cfg.train.unit == "epochs" and cfg.train.length == 60
    assert [p.lr for p in cfg.train.schedule] == [5e-5, 1e-4, 2e-4, 1e-4, 5e-5]
    assert [p.until for p in cfg.train.schedule] == [2, 8, 30, 45, 60]
    assert (cfg.loss.w_color, cfg.loss.w_structure, cfg.loss.w_sparse_depth, cfg.loss.w_smoothness) == (0.15, 0.95, 2.0, 2.0)
    assert cfg.strategy.name == "finetune"


def test_lr_schedule_is_piecewise_constant():
    cfg = build_config(overrides=base())
    assert [cfg.train.lr_at(e) for e in (0, 1, 2, 7, 8, 29, 30, 44, 45, 59)] == [
        5e-5, 5e-5, 1e-4, 1e-4, 2e-4, 2e-4, 1e-4, 1e-4, 5e-5, 5e-5,
    ]


def test_presets_scale_down_only_what_they_name():
    quick = build_config(preset="quick", overrides=base())
    assert quick.preset == "quick" and quick.train.unit == "steps" and quick.train.length == 300
    assert quick.loss.w_smoothness == 0.1 and quick.loss.w_sparse_depth == 2.0
    smoke = build_config(preset="smoke", overrides=base())
    assert smoke.train.length < quick.train.length
    assert set(PRESETS) == {"smoke", "quick", "paper"}
    assert build_config(preset="paper", overrides=base()).train.length == 60


def test_file_then_overrides_then_set_items(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("model: scaffold-unet\nsequence: synthetic-kitti-waymo-vkitti\nseed: 3\ntrain:\n  batch_size: 6\n")
    cfg = build_config(preset="smoke", config_file=path, overrides={"seed": 5}, set_items=["train.batch_size=2", "loss.w_color=0.3"])
    assert cfg.seed == 5 and cfg.train.batch_size == 2 and cfg.loss.w_color == 0.3
    assert cfg.sequence == "synthetic-kitti-waymo-vkitti"
    assert cfg.train.length == PRESETS["smoke"]["train"]["schedule"][-1]["until"]
    jpath = tmp_path / "run.json"
    jpath.write_text(json.dumps(base(seed=9)))
    assert build_config(config_file=jpath).seed == 9


def test_invalid_values_name_the_field():
    with pytest.raises(ConfigError, match=r"train\.batch_size: Input should be greater than or equal to 1 \(got 0\)"):
        build_config(overrides=base(), set_items=["train.batch_size=0"])
    with pytest.raises(ConfigError, match=r"loss\.w_smoothness"):
        build_config(overrides=base(), set_items=["loss.w_smoothness=-1"])
    with pytest.raises(ConfigError, match=r"train\.bacth_size: Extra inputs are not permitted"):
        build_config(overrides=base(), set_items=["train.bacth_size=4"])
    with pytest.raises(ConfigError, match=r"device"):
        build_config(overrides=base(device="tpu"))
    with pytest.raises(ConfigError, match=r"sequence: Field required"):
        build_config(overrides={"model": {"name": "x"}})
    with pytest.raises(ConfigError, match=r"train\.schedule.*must increase"):
        build_config(overrides=base(train={"schedule": [{"lr": 1e-3, "until": 5}, {"lr": 1e-4, "until": 5}]}))
    with pytest.raises(ConfigError, match=r"unknown preset 'quik'. Did you mean 'quick'"):
        build_config(preset="quik", overrides=base())


def test_bad_files_and_overrides(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        build_config(config_file=tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml is not valid"):
        build_config(config_file=bad)
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        build_config(config_file=listing)
    with pytest.raises(ConfigError, match="key.path=value"):
        parse_override("train.batch_size")


def test_hash_ignores_device_but_not_seed():
    a = build_config(preset="smoke", overrides=base())
    b = build_config(preset="smoke", overrides=base(device="auto"))
    c = build_config(preset="smoke", overrides=base(seed=1))
    assert a.hash() == b.hash() != c.hash()
    assert len(a.hash()) == 64


def test_dataset_options_merge_common_then_own():
    cfg = build_config(preset="smoke", overrides=base(data={"datasets": {"synthetic-void": {"options": {"num_train": 7}}}}))
    assert cfg.data.for_dataset("synthetic-void").options["num_train"] == 7
    assert cfg.data.for_dataset("synthetic-nyu_v2").options["num_train"] == PRESETS["smoke"]["data"]["common_options"]["num_train"]


def test_name_shorthands_merge_with_set_items():
    cfg = build_config(preset="smoke", overrides=base(strategy="ewc"), set_items=["strategy.params.lambda_ewc=3", "model.options.width=8"])
    assert cfg.strategy.name == "ewc" and cfg.strategy.params == {"lambda_ewc": 3}
    assert cfg.model.name == "scaffold-unet" and cfg.model.options == {"width": 8}
