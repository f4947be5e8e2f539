"""Hostile publisher trees: random bytes where a text file, an image or a depth map should be.
Each gives one line naming the file and what it should hold; ``prepare`` refuses a tree whose
files are not what they claim (or, under ``on_bad_sample: skip``, leaves their samples out);
``verify`` and ``inspect vkitti`` find the KITTI root that ``prepare`` was given."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from publisher_fixtures import write_kitti, write_kitti_masks, write_vkitti, write_void
from typer.testing import CliRunner

from uncle_bench.cli import app
from uncle_bench_plugins.datasets.publisher import KITTI, VOID, DatasetError, ScanNet, VirtualKITTI

runner = CliRunner()


def _random(path: Path, n: int = 600, seed: int = 0) -> None:
    """``n`` random bytes that are not UTF-8 (the first is 0xff)."""
    path.write_bytes(b"\xff" + np.random.default_rng(seed).bytes(n - 1))


def _one_error_line(*args: str) -> str:
    out = runner.invoke(app, list(args), catch_exceptions=False)
    assert out.exit_code == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    return lines[0]


# -- text files -----------------------------------------------------------------------------


def test_random_bytes_in_kitti_calibration_name_the_file(tmp_path):
    write_kitti(tmp_path)
    calib = tmp_path / "2011_09_26" / "calib_cam_to_cam.txt"
    _random(calib)
    line = _one_error_line("prepare", "kitti", "--root", str(tmp_path))
    assert line == (f"error: KITTI calibration file {calib}: not text (byte 0xff at offset 0 is "
                    "not UTF-8); expected 'KEY: numbers' lines (P_rect_02: 12 numbers, ...) from "
                    "<date>_calib.zip")
    assert not (tmp_path / ".uncle-bench" / "kitti" / "manifest.json").exists()


def test_random_bytes_in_a_void_list_name_the_file(tmp_path):
    write_void(tmp_path, n_train=55)
    listing = tmp_path / "void_1500" / "test_ground_truth.txt"
    _random(listing)
    line = _one_error_line("prepare", "void", "--root", str(tmp_path))
    assert line == (f"error: dataset 'void': list {listing}: not text (byte 0xff at offset 0 is "
                    "not UTF-8); expected one path per line, relative to void_release/")


def test_random_bytes_in_vkitti_and_scannet_text_name_the_file(tmp_path):
    write_vkitti(tmp_path / "vkitti", scenes=("Scene01",))
    table = tmp_path / "vkitti" / "Scene01" / "clone" / "extrinsic.txt"
    _random(table)
    write_kitti_masks(tmp_path / "kitti")
    with pytest.raises(DatasetError) as info:
        VirtualKITTI(str(tmp_path / "vkitti"), {"kitti_root": str(tmp_path / "kitti")}).prepare()
    assert str(info.value).startswith(f"VKITTI table {table}: not text (byte 0xff at offset 0")
    assert "rows of 18 numbers" in str(info.value)
    (tmp_path / "scannet").mkdir()
    split = tmp_path / "scannet" / "scannetv2_train.txt"
    _random(split)
    with pytest.raises(DatasetError, match=r"^ScanNet split list .*scannetv2_train.txt: not text"):
        ScanNet(str(tmp_path / "scannet"), {"format": "publisher"}).prepare()


def test_garbage_text_where_numbers_belong_names_the_file(tmp_path):
    write_kitti(tmp_path)
    sel = tmp_path / "depth_selection" / "val_selection_cropped" / "intrinsics"
    bad = sorted(sel.iterdir())[0]
    bad.write_text("seven hundred twenty one\n")
    with pytest.raises(DatasetError) as info:
        KITTI(str(tmp_path), {"format": "publisher"}).prepare()
    message = str(info.value)
    assert message.startswith(f"intrinsics file {bad}: not numbers (")
    assert message.endswith("; expected 9 numbers (a 3x3 matrix)") and "\n" not in message


# -- prepare checks what it indexes ---------------------------------------------------------


def _test_frame(root: Path, folder: str) -> Path:
    """A file of the second frame of VOID's test sequence (every test frame is a sample)."""
    return sorted((root / "void_1500" / "data" / "classroom6" / folder).iterdir())[1]


def test_prepare_refuses_a_void_tree_of_random_bytes(tmp_path):
    write_void(tmp_path, n_train=55)
    for i, path in enumerate(sorted((tmp_path / "void_1500" / "data").rglob("*.*"))):
        _random(path, seed=i)
    first = tmp_path / "void_1500/data/birthplace_of_internet/K.txt"  # the first name, sorted
    line = _one_error_line("prepare", "void", "--root", str(tmp_path))
    assert line == (f"error: {first}: not text (byte 0xff at offset 0 is not UTF-8); expected a "
                    "3x3 matrix (9 numbers) or 4x4 (16) as text")
    assert not (tmp_path / ".uncle-bench").exists()


@pytest.mark.parametrize("folder, spoil, reason", [
    ("image", "random", "cannot be decoded as an image; expected a PNG or JPEG image"),
    ("ground_truth", "random",
     "cannot be decoded as an image; expected a single-channel 16-bit PNG"),
    ("sparse_depth", "8-bit", "expected a single-channel 16-bit PNG, got an 8-bit grey PNG"),
    ("sparse_depth", "colour", "expected a single-channel 16-bit PNG, got an 8-bit colour PNG"),
    ("ground_truth", "truncated",
     "cannot be decoded as an image; expected a single-channel 16-bit PNG"),
    ("validity_map", "colour", "expected a single-channel PNG, got an 8-bit colour PNG"),
    ("absolute_pose", "short", "pose hold 3 numbers; expected a 3x4 or 4x4 matrix (camera to "
                               "world) as text"),
])
def test_prepare_names_the_first_file_that_is_not_what_it_claims(tmp_path, folder, spoil, reason):
    write_void(tmp_path, n_train=55)
    bad = _test_frame(tmp_path, folder)
    if spoil == "random":
        _random(bad)
    elif spoil == "8-bit":
        cv2.imwrite(str(bad), np.full((24, 32), 7, np.uint8))
    elif spoil == "colour":
        cv2.imwrite(str(bad), np.full((24, 32, 3), 7, np.uint8))
    elif spoil == "truncated":
        bad.write_bytes(bad.read_bytes()[: os.path.getsize(bad) // 2])
    else:
        bad.write_text("1 2 3\n")
    with pytest.raises(DatasetError) as info:
        VOID(str(tmp_path), {"format": "publisher"}).prepare()
    assert str(info.value) == f"{bad}: {reason}"


def test_prepare_skips_the_samples_of_a_bad_file_when_asked(tmp_path):
    write_void(tmp_path, n_train=55)
    good = VOID(str(tmp_path), {"format": "publisher", "prepared": str(tmp_path / "good")})
    good.prepare()
    image = _test_frame(tmp_path, "image")
    _random(image)
    ad = VOID(str(tmp_path), {"format": "publisher", "on_bad_sample": "skip",
                              "prepared": str(tmp_path / "skip")})
    ad.prepare()
    assert ad.num_eval() == good.num_eval() - 1 and ad.num_train() == good.num_train()
    rel = image.relative_to(tmp_path).as_posix()
    assert rel not in {s["image"] for s in ad.manifest["splits"]["test"]}
    assert {"path": str(image), "reason": "cannot be decoded as an image; expected a PNG or "
            "JPEG image"} in ad.manifest["skipped"]
    ad.eval_sample(0)  # what is left reads


def test_prepare_refuses_a_kitti_depth_map_of_random_bytes(tmp_path):
    write_kitti(tmp_path)
    depth = tmp_path / "train/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_03/0000000006.png"
    _random(depth)
    line = _one_error_line("prepare", "kitti", "--root", str(tmp_path))
    assert line == (f"error: {depth}: cannot be decoded as an image; expected a single-channel "
                    "16-bit PNG")


def test_prepare_refuses_a_vkitti_lidar_mask_of_random_bytes(tmp_path):
    write_vkitti(tmp_path / "vkitti")
    write_kitti_masks(tmp_path / "kitti")
    mask = tmp_path / "kitti/train/2011_09_28_drive_0001_sync/proj_depth/velodyne_raw/image_02/0000000001.png"
    _random(mask)
    line = _one_error_line("prepare", "vkitti", "--root", str(tmp_path / "vkitti"),
                           "--kitti-root", str(tmp_path / "kitti"), "--option", "masks_per_frame=2")
    assert line == (f"error: {mask}: cannot be decoded as an image; expected a single-channel "
                    "16-bit PNG")


# -- the KITTI root of VKITTI ---------------------------------------------------------------


def test_verify_and_inspect_vkitti_reuse_the_kitti_root_prepare_was_given(tmp_path, monkeypatch):
    monkeypatch.delenv("UNCLE_BENCH_KITTI_ROOT", raising=False)
    root, kitti = tmp_path / "vkitti", tmp_path / "kitti"
    write_vkitti(root)
    write_kitti_masks(kitti)
    opts = ["--option", "masks_per_frame=2", "--option", "test_masks_per_frame=1"]
    out = runner.invoke(app, ["prepare", "vkitti", "--root", str(root), "--kitti-root", str(kitti),
                              "--json", *opts])
    assert out.exit_code == 0, out.stderr
    checksum = json.loads(out.stdout)["checksum"]
    manifest = root / ".uncle-bench" / "vkitti" / "manifest.json"
    assert json.loads(manifest.read_text())["local"] == {"kitti_root": str(kitti)}

    ok = runner.invoke(app, ["verify", "vkitti", "--root", str(root), *opts])
    assert ok.exit_code == 0, ok.stderr
    assert ok.stdout.startswith("dataset vkitti: ok (4 train, 8 test samples;")
    sample = runner.invoke(app, ["inspect", "vkitti", "--root", str(root), "--split", "test",
                                 "--out", str(tmp_path / "s.npz"), *opts])
    assert sample.exit_code == 0, sample.stderr
    assert np.load(tmp_path / "s.npz")["sparse_depth"].shape == (30, 50)

    # the KITTI root is this machine's: another place gives the same checksum, and prepare
    # given it again records it
    moved = tmp_path / "kitti-moved"
    kitti.rename(moved)
    assert runner.invoke(app, ["verify", "vkitti", "--root", str(root), *opts]).exit_code == 2
    again = runner.invoke(app, ["prepare", "vkitti", "--root", str(root), "--kitti-root",
                                str(moved), "--json", *opts])
    assert json.loads(again.stdout)["checksum"] == checksum
    assert json.loads(manifest.read_text())["local"] == {"kitti_root": str(moved)}
    assert runner.invoke(app, ["verify", "vkitti", "--root", str(root), *opts]).exit_code == 0
    assert runner.invoke(app, ["verify", "vkitti", "--root", str(root), "--kitti-root",
                               str(moved), *opts]).exit_code == 0

    # a manifest that records no KITTI root: one line naming the option, exit 2
    body = json.loads(manifest.read_text())
    del body["local"]
    manifest.write_text(json.dumps(body))
    line = _one_error_line("verify", "vkitti", "--root", str(root), *opts)
    assert line.startswith("error: dataset 'vkitti' samples its sparse depth with KITTI lidar "
                           "masks: name the KITTI root with --kitti-root")
