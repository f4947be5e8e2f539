"""``uncle-bench prepare | verify | inspect``, the manifest (atomic, resumable, checksummed), the
``format`` switch, the fingerprint a run records, and a run on publisher-layout trees."""

from __future__ import annotations

import json

import numpy as np
import pytest
from publisher_fixtures import frame_colour, write_kitti, write_void
from typer.testing import CliRunner

from uncle_bench.cli import app
from uncle_bench.core.loader import get_registry
from uncle_bench.engine.build import build_adapters
from uncle_bench.engine.config import build_config, stable_hash
from uncle_bench_plugins.datasets.publisher import KITTI, VOID
from uncle_bench_plugins.datasets.publisher import base as base_module

runner = CliRunner()


def test_prepare_verify_inspect(tmp_path):
    root = tmp_path / "kitti"
    wrote = write_kitti(root)
    out = tmp_path / "prepared"
    res = runner.invoke(app, ["prepare", "kitti", "--root", str(root), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["num_train"] == 8 and summary["num_eval"] == 2 and summary["format"] == "publisher"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["checksum"] == summary["checksum"]
    assert all(size > 0 for size in manifest["files"].values())
    res = runner.invoke(app, ["verify", "kitti", "--root", str(root), "--prepared", str(out)])
    assert res.exit_code == 0 and "ok (8 train, 2 test" in res.output, res.output
    sample = tmp_path / "s.npz"
    res = runner.invoke(app, ["inspect", "kitti", "--root", str(root), "--prepared", str(out),
                              "--split", "train", "--index", "1", "--out", str(sample), "--png"])
    assert res.exit_code == 0, res.output
    with np.load(sample) as z:
        assert z["image"].dtype == np.uint8 and z["image"].shape == (24, 40, 3)
        assert tuple(z["image"][0, 0]) == frame_colour(6) and tuple(z["image_prev"][0, 0]) == frame_colour(5)
        assert z["sparse_depth"].dtype == np.float32
        assert np.array_equal(z["sparse_depth"], wrote["sparse"][("image_02", 6)].astype(np.float32))
        assert np.array_equal(z["validity"], (wrote["sparse"][("image_02", 6)] > 0).astype(np.uint8))
        assert np.array_equal(z["ground_truth"], wrote["gt"][("image_02", 6)].astype(np.float32))
        assert z["intrinsics"].shape == (3, 3) and z["intrinsics"].dtype == np.float32
    assert (tmp_path / "s.png").is_file()
    import cv2
    assert cv2.imread(str(tmp_path / "s.png")).shape == (48, 120, 3)  # 3 frames over 2 depth maps
    # a changed file fails verify, naming it
    victim = root / "depth_selection/val_selection_cropped/groundtruth_depth"
    path = sorted(victim.iterdir())[0]
    path.write_bytes(path.read_bytes() + b"x")
    res = runner.invoke(app, ["verify", "kitti", "--root", str(root), "--prepared", str(out)])
    assert res.exit_code == 2 and f"changed: {path}" in res.output
    path.unlink()
    res = runner.invoke(app, ["verify", "kitti", "--root", str(root), "--prepared", str(out)])
    assert res.exit_code == 2 and f"missing: {path}" in res.output
    res = runner.invoke(app, ["inspect", "kitti", "--root", str(root), "--prepared", str(out),
                              "--split", "test", "--index", "5", "--out", str(sample)])
    assert res.exit_code == 2 and "test index 5 out of range 0..1" in res.output


def test_manifest_is_atomic_checked_and_resumable(tmp_path, monkeypatch):
    root = tmp_path / "void"
    write_void(root, n_train=55)
    out = tmp_path / "prepared"
    calls = []
    real = base_module.mf.write

    def crash(body, path):
        calls.append(path)
        raise KeyboardInterrupt

    monkeypatch.setattr(base_module.mf, "write", crash)
    with pytest.raises(KeyboardInterrupt):
        VOID(str(root), {"format": "publisher", "prepared": str(out)}).prepare()
    assert calls and not (out / "manifest.json").exists()  # an interrupted prepare leaves none
    monkeypatch.setattr(base_module.mf, "write", real)
    ad = VOID(str(root), {"format": "publisher", "prepared": str(out)})
    ad.prepare()
    checksum = ad.fingerprint()["manifest"]
    path = out / "manifest.json"
    text = path.read_text()
    path.write_text(text.replace('"skip_first":30', '"skip_first":31'))
    with pytest.raises(ValueError, match=r"manifest.json: the manifest's checksum does not match"):
        VOID(str(root), {"format": "publisher", "prepared": str(out)}).prepare()
    path.write_text(text)
    # other options that shape the lists prepare again; selection options do not
    again = VOID(str(root), {"format": "publisher", "prepared": str(out), "num_train": 2})
    assert again.fingerprint()["manifest"] == checksum and "subset" in again.fingerprint()
    assert again.num_train() == 2
    other = VOID(str(root), {"format": "publisher", "prepared": str(out), "gap": 5})
    assert other.fingerprint()["manifest"] != checksum and other.num_train() == 15


def test_format_auto_keeps_the_uncle_file_lists(tmp_path):
    from test_file_lists import short_names, write_dataset

    write_dataset(tmp_path, "", "", short_names("void"))
    ad = VOID(str(tmp_path))
    assert ad.resolved_format() == "uncle" and ad.num_train() == 2
    assert ad.fingerprint()["format"] == "uncle"
    # the UnCLe lists' fingerprint covers the listed files' sizes, not only their number
    before = ad.fingerprint()["content"]
    first = (tmp_path / VOID(str(tmp_path))._lists().lists["eval_ground_truth"][0])
    first.write_bytes(first.read_bytes() + b"\0")
    assert VOID(str(tmp_path)).fingerprint()["content"] != before
    res = runner.invoke(app, ["prepare", "void", "--root", str(tmp_path), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["format"] == "uncle"
    out = tmp_path / "s.npz"  # inspect works on the UnCLe lists too (the interface default)
    res = runner.invoke(app, ["inspect", "void", "--root", str(tmp_path), "--split", "test",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    with np.load(out) as z:
        assert z["image"].dtype == np.uint8 and z["ground_truth"].dtype == np.float32
        assert z["image"].shape[:2] == z["sparse_depth"].shape == z["validity"].shape
    forced = VOID(str(tmp_path), {"format": "publisher"})
    with pytest.raises(ValueError, match=r"list .*void_1500/train_image.txt not found"):
        forced.prepare()


def test_root_from_the_environment_and_a_clear_error_without(tmp_path, monkeypatch):
    monkeypatch.delenv("UNCLE_BENCH_KITTI_ROOT", raising=False)
    res = runner.invoke(app, ["prepare", "kitti"])
    assert res.exit_code == 2 and "UNCLE_BENCH_KITTI_ROOT" in res.output
    write_kitti(tmp_path)
    monkeypatch.setenv("UNCLE_BENCH_KITTI_ROOT", str(tmp_path))
    assert KITTI().num_train() == 8


def test_run_fingerprint_is_the_manifest_checksum(tmp_path):
    write_kitti(tmp_path)
    config = build_config(preset="smoke", overrides={
        "model": "scaffold-unet", "sequence": "kitti-waymo-vkitti",
        "data": {"datasets": {"kitti": {"root": str(tmp_path), "options": {"format": "publisher"}}}}})
    kitti = build_adapters(config, get_registry())[0]
    kitti.prepare()
    m = json.loads((tmp_path / ".uncle-bench/kitti/manifest.json").read_text())
    fp = kitti.fingerprint()
    assert fp["manifest"] == m["checksum"] and "root" not in fp  # the data, not where it is
    assert "subset" not in fp  # the smoke preset's 12 training samples keep all 8
    # the same download elsewhere gives the same fingerprint; another download does not
    import shutil

    copy = tmp_path.parent / (tmp_path.name + "-copy")
    shutil.copytree(tmp_path, copy, ignore=shutil.ignore_patterns(".uncle-bench"))
    there = KITTI(str(copy), {"format": "publisher"})
    assert stable_hash(there.fingerprint()) == stable_hash(fp)
    extra = copy / "depth_selection/val_selection_cropped/groundtruth_depth"
    first = sorted(extra.iterdir())[0]
    first.write_bytes(first.read_bytes() + b"\0")
    changed = KITTI(str(copy), {"format": "publisher", "prepared": str(copy / "p2")})
    assert changed.fingerprint()["manifest"] != fp["manifest"]  # a file's size is in the checksum


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:.*predicted pixels are at the output bounds")  # 6 steps on noise
def test_run_kitti_waymo_vkitti_on_publisher_trees(tmp_path):
    """The paper's outdoor sequence on the three publisher layouts (KITTI gives no poses, so the
    pose network is used); the run's provenance names each manifest's checksum."""
    from publisher_fixtures import (
        waymo_frame_bytes,
        waymo_scene,
        write_kitti_masks,
        write_tfrecord,
        write_vkitti,
    )

    from uncle_bench.engine.runner import run_sequence
    from uncle_bench.results.store import ResultStore

    write_kitti(tmp_path / "kitti")
    write_kitti_masks(tmp_path / "masks")  # (a real KITTI root has raw frames for them too)
    write_vkitti(tmp_path / "vkitti")
    scene = waymo_scene()
    records = [waymo_frame_bytes(scene, fr) for fr in scene["frames"]]
    for split in ("training", "validation"):
        write_tfrecord(tmp_path / "waymo" / split / "segment-1.tfrecord", records)
    datasets = {name: {"root": str(tmp_path / name), "options": {"format": "publisher"}}
                for name in ("kitti", "waymo", "vkitti")}
    datasets["vkitti"]["options"].update(kitti_root=str(tmp_path / "masks"), masks_per_frame=2)
    datasets["waymo"]["options"]["test_subsample"] = 1
    config = build_config(preset="smoke", overrides={
        "model": "scaffold-unet", "sequence": "kitti-waymo-vkitti", "data": {"datasets": datasets}},
        set_items=["train.pose=network", "train.crop=none", "train.batch_size=1"])
    result = run_sequence(config, db_url=f"sqlite:///{tmp_path / 'r.sqlite'}", workdir=tmp_path / "w")
    assert result.matrices["mae"].shape == (4, 3) and np.isfinite(result.matrices["mae"]).all()
    run = ResultStore(f"sqlite:///{tmp_path / 'r.sqlite'}").runs()[0]
    for name in ("kitti", "waymo", "vkitti"):
        manifest = json.loads((tmp_path / name / ".uncle-bench" / name / "manifest.json").read_text())
        adapter = get_registry().dataset(name)(str(tmp_path / name), {**datasets[name]["options"],
                                                                      **config.data.common_options})
        assert adapter.fingerprint()["manifest"] == manifest["checksum"]
        assert run["data_fingerprints"][name] == stable_hash(adapter.fingerprint())


def test_an_interrupted_prepare_resumes_with_the_derived_files_it_wrote(tmp_path, monkeypatch):
    from publisher_fixtures import write_scannet

    from uncle_bench_plugins.datasets.publisher import ScanNet
    from uncle_bench_plugins.datasets.publisher import scannet as scannet_module

    write_scannet(tmp_path, n_frames=4)
    opts = {"format": "publisher", "train_subsample": 1, "test_subsample": 1,
            "min_points_train": 10, "min_points_test": 10}
    real, calls = scannet_module.fast_points, []

    def interrupted(*args, **kwargs):  # the fourth frame's corners never get computed
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(scannet_module, "fast_points", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ScanNet(str(tmp_path), opts).prepare()
    prepared = tmp_path / ".uncle-bench" / "scannet"
    assert not (prepared / "manifest.json").exists()
    written = sorted(prepared.rglob("*.png"))
    assert len(written) == 3 and not list(prepared.rglob("*.tmp"))
    monkeypatch.setattr(scannet_module, "fast_points", lambda *a, **k: (calls.append(2), real(*a, **k))[1])
    ad = ScanNet(str(tmp_path), opts)
    ad.prepare()
    assert calls.count(2) == 2 + 4 - 3  # only the frames not yet written: 2 train + 4 test - 3
    assert ad.num_train() == 2 and ad.num_eval() == 4
