"""KITTI, Virtual KITTI 2 and Waymo read from fixture trees in their publishers' formats: the
depths in metres, K, triplet order, poses, crops and errors that come out match what was written."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from publisher_fixtures import (
    KITTI_K,
    frame_colour,
    waymo_frame_bytes,
    waymo_scene,
    write_kitti,
    write_kitti_masks,
    write_tfrecord,
    write_vkitti,
    write_waymo_v2,
)

from uncle_bench.api.testing import check_dataset
from uncle_bench_plugins.datasets.publisher import KITTI, VirtualKITTI, Waymo
from uncle_bench_plugins.datasets.publisher.base import DatasetError


def _colour(t: torch.Tensor) -> tuple[int, ...]:
    return tuple(int(v) for v in (t[:, 0, 0] * 255).round())


def _near(t: torch.Tensor, f: int, tol: int = 4) -> bool:
    """The top-left colour of a JPEG frame is frame f's, within JPEG error."""
    return max(abs(a - b) for a, b in zip(_colour(t), frame_colour(f))) <= tol


# -- KITTI ----------------------------------------------------------------------------------


def test_kitti_reads_depth_completion_and_raw(tmp_path):
    wrote = write_kitti(tmp_path)
    ad = KITTI(str(tmp_path), {"format": "publisher"})
    ad.prepare()
    assert ad.num_train() == 8 and ad.num_eval() == 2  # 4 frames x 2 cameras; 2 val frames
    keys = [ad.entry("train", i)["key"] for i in range(8)]
    assert keys == sorted(keys)
    s = ad.train_sample(0)
    assert s.key == "train/2011_09_26_drive_0001_sync/image_02/0000000005"
    assert _colour(s.prev) == frame_colour(4) and _colour(s.image) == frame_colour(5) \
        and _colour(s.next) == frame_colour(6)
    assert torch.equal(s.sparse_depth[0], torch.from_numpy(wrote["sparse"][("image_02", 5)]).float())
    assert torch.allclose(s.intrinsics, torch.from_numpy(KITTI_K).float())  # P_rect_02
    assert s.pose_prev is None  # KITTI gives no poses here
    right = ad.train_sample(4)
    assert right.key.endswith("image_03/0000000005")
    e = ad.eval_sample(1)
    val = wrote["val"][1]
    assert e.key == f"eval/{val['key']}"
    assert torch.equal(e.ground_truth[0], torch.from_numpy(val["gt"]).float())
    assert torch.equal(e.sparse_depth[0], torch.from_numpy(val["sparse"]).float())
    assert torch.allclose(e.intrinsics, torch.from_numpy(val["K"]).float())
    assert tuple(e.image.shape) == (3, 16, 32)
    # training samples carry the annotated ground truth where it exists (inspect shows it)
    gt = ad.inspect_sample("train", 1)  # frame 6: gt_every=2
    assert np.array_equal(gt["ground_truth"], wrote["gt"][("image_02", 6)].astype(np.float32))
    assert "ground_truth" not in ad.inspect_sample("train", 0)
    check_dataset(KITTI, root=str(tmp_path), options={"format": "publisher"})


def test_kitti_errors_name_the_file(tmp_path):
    write_kitti(tmp_path)
    calib = tmp_path / "2011_09_26" / "calib_cam_to_cam.txt"
    calib.write_text(calib.read_text().replace("P_rect_02:", "P_rect_02: 1 2"))
    with pytest.raises(DatasetError, match=r"calib_cam_to_cam.txt: P_rect_02 holds 14 numbers"):
        KITTI(str(tmp_path), {"format": "publisher"}).prepare()
    calib.unlink()
    with pytest.raises(DatasetError, match=r"calibration file not found: .*calib_cam_to_cam.txt"):
        KITTI(str(tmp_path), {"format": "publisher"}).prepare()


def test_kitti_missing_raw_frame_stops_or_is_skipped(tmp_path):
    write_kitti(tmp_path)
    (tmp_path / "2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000006.png").unlink()
    with pytest.raises(DatasetError, match=r"0000000006.png: raw image of this velodyne_raw map"):
        KITTI(str(tmp_path), {"format": "publisher"}).prepare()
    ad = KITTI(str(tmp_path), {"format": "publisher", "on_bad_sample": "skip",
                               "prepared": str(tmp_path / "p2")})
    ad.prepare()
    # frame 6 is bad; frames 5 and 7 lose a neighbour; frame 8 remains on image_02
    assert [ad.entry("train", i)["key"][-13:] for i in range(ad.num_train())][:1] == ["02/0000000008"]
    assert any("raw image" in s["reason"] for s in ad.manifest["skipped"])
    # an 8-bit depth map is refused with its path when read
    import cv2
    path = tmp_path / "train/2011_09_26_drive_0001_sync/proj_depth/velodyne_raw/image_02/0000000008.png"
    cv2.imwrite(str(path), np.zeros((24, 40), np.uint8))
    strict = KITTI(str(tmp_path), {"format": "publisher", "prepared": str(tmp_path / "p2")})
    with pytest.raises(DatasetError, match=r"0000000008.png: expected a single-channel 16-bit"):
        strict.train_sample(0)  # the same manifest: the bad-sample policy is read-only
    skip = KITTI(str(tmp_path), {"format": "publisher", "on_bad_sample": "skip",
                                 "prepared": str(tmp_path / "p2")})
    with pytest.warns(RuntimeWarning, match="skipped bad sample"):
        s = skip.train_sample(0)  # replaced by the next good one, counted
    assert s.key.endswith("image_03/0000000005") and len(skip.bad_samples) == 1


# -- Virtual KITTI 2 ------------------------------------------------------------------------


def test_vkitti_depth_in_cm_masks_poses_and_parallax(tmp_path):
    root, kroot = tmp_path / "vkitti", tmp_path / "kitti"
    wrote = write_vkitti(root)
    masks = write_kitti_masks(kroot)
    opts = {"format": "publisher", "kitti_root": str(kroot), "masks_per_frame": 2,
            "test_masks_per_frame": 1}
    ad = VirtualKITTI(str(root), opts)
    ad.prepare()
    # Scene01 train: frames 1, 2 have both neighbours; Camera_0 moves 6 m into frame 2, so its
    # frames 1 and 2 fail the parallax check; Camera_1 keeps 1 and 2 -> 2 frames x 2 masks
    assert ad.num_train() == 4
    assert ad.num_eval() == 8  # Scene02: 4 frames x 2 cameras x 1 mask
    s = ad.train_sample(0)
    assert s.key == "train/Scene01/clone/Camera_1/00001/00"
    assert _near(s.prev, 10) and _near(s.image, 11) and _near(s.next, 12)
    assert not _near(s.prev, 12) and not _near(s.image, 10)
    cm = wrote["depth_cm"][("Scene01", "clone", 1, 1)]
    entry = ad.entry("train", 0)
    mask = masks[entry["mask"][len("@kitti/"):]]
    expected = np.where(mask & (cm < 65000), cm / 100.0, 0.0)
    assert np.allclose(s.sparse_depth[0].numpy(), expected, atol=1e-5)
    assert float(s.sparse_depth.max()) < 650  # no sky points
    fx, fy, cx, cy = wrote["K"][("Scene01", "clone", 1, 1)]
    assert torch.allclose(s.intrinsics, torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]))
    # the camera moves 0.5 m forward per frame (world->camera t_z = -0.5 f): a point of camera t
    # is 0.5 m further in camera t-1
    point = torch.tensor([1.0, 2.0, 3.0, 1.0])
    assert torch.allclose(s.pose_prev @ point, torch.tensor([1.0, 2.0, 3.5, 1.0]), atol=1e-5)
    assert torch.allclose(s.pose_next @ point, torch.tensor([1.0, 2.0, 2.5, 1.0]), atol=1e-5)
    e = ad.inspect_sample("test", 0)
    cm = wrote["depth_cm"][("Scene02", "clone", 0, 0)]
    assert np.allclose(e["ground_truth"], np.where(cm >= 65000, 0, cm / 100.0), atol=1e-5)
    assert e["ground_truth"][:3].max() == 0  # sky is invalid
    assert any("camera motion" in s["reason"] for s in ad.manifest["skipped"])
    # the same options draw the same masks; another mask seed draws others
    again = VirtualKITTI(str(root), {**opts, "prepared": str(tmp_path / "again")})
    assert again.fingerprint()["manifest"] == ad.fingerprint()["manifest"]
    other = VirtualKITTI(str(root), {**opts, "mask_seed": 5, "prepared": str(tmp_path / "o")})
    assert other.fingerprint()["manifest"] != ad.fingerprint()["manifest"]


def test_vkitti_needs_the_kitti_root(tmp_path, monkeypatch):
    write_vkitti(tmp_path)
    monkeypatch.delenv("UNCLE_BENCH_KITTI_ROOT", raising=False)
    with pytest.raises(DatasetError, match=r"--kitti-root"):
        VirtualKITTI(str(tmp_path), {"format": "publisher"}).prepare()
    with pytest.raises(DatasetError, match=r"no KITTI velodyne_raw masks under"):
        VirtualKITTI(str(tmp_path), {"format": "publisher", "kitti_root": str(tmp_path)}).prepare()
    write_kitti_masks(tmp_path / "kitti")
    (tmp_path / "Scene01/clone/intrinsic.txt").write_text("frame cameraID K[0,0]\n0 0 1 2\n")
    with pytest.raises(DatasetError, match=r"intrinsic.txt, line 2: 4 columns, expected 6"):
        VirtualKITTI(str(tmp_path), {"format": "publisher",
                                     "kitti_root": str(tmp_path / "kitti")}).prepare()


# -- Waymo ----------------------------------------------------------------------------------


def _check_waymo(ad: Waymo, scene: dict) -> None:
    ad.prepare()
    assert ad.num_train() == 1 and ad.num_eval() == 3  # 3 frames: one triplet; test: all frames
    s = ad.train_sample(0)
    assert _near(s.prev, 0, 12) and _near(s.image, 1, 12) and _near(s.next, 2, 12)  # JPEG
    f_u, f_v, c_u, c_v = scene["intrinsic"][:4]
    assert torch.allclose(s.intrinsics, torch.tensor([[f_u, 0, c_u], [0, f_v, c_v], [0, 0, 1.0]]))
    truth = scene["frames"][1]["truth"]
    gt = ad.inspect_sample("train", 0)["ground_truth"]
    sparse = s.sparse_depth[0].numpy()
    assert len(truth) > 20
    for (y, x), (depth, row) in truth.items():
        assert gt[y, x] == pytest.approx(depth, abs=3e-3)
        # sparse depth: TOP first return, every 2nd beam (reversed rows: row r of the image)
        assert sparse[y, x] == (pytest.approx(depth, abs=3e-3) if row % 2 == 0 else 0.0)
    assert int((gt > 0).sum()) == len(truth)
    # the vehicle drives 1.5 m forward per frame: a point 10 m ahead of camera t is 11.5 m ahead
    # of camera t-1 (harness axes: z forward)
    p = torch.tensor([0.0, 0.0, 10.0, 1.0])
    assert torch.allclose(s.pose_prev @ p, torch.tensor([0.0, 0.0, 11.5, 1.0]), atol=1e-4)
    e = ad.eval_sample(0)
    assert tuple(e.ground_truth.shape) == (1, 48, 64)


def test_waymo_v2_parquet(tmp_path):
    pytest.importorskip("pyarrow")
    scene = waymo_scene()
    write_waymo_v2(tmp_path, scene, "training")
    write_waymo_v2(tmp_path, scene, "validation")
    ad = Waymo(str(tmp_path), {"format": "publisher", "test_subsample": 1})
    _check_waymo(ad, scene)
    assert ad.manifest["layout"] == "waymo-v2-parquet"


def test_waymo_v1_tfrecord_without_tensorflow(tmp_path):
    scene = waymo_scene()
    records = [waymo_frame_bytes(scene, fr) for fr in scene["frames"]]
    write_tfrecord(tmp_path / "training" / "segment-1_with_camera_labels.tfrecord", records)
    write_tfrecord(tmp_path / "validation" / "segment-2_with_camera_labels.tfrecord", records)
    ad = Waymo(str(tmp_path), {"format": "publisher", "test_subsample": 1})
    _check_waymo(ad, scene)
    assert ad.manifest["layout"] == "waymo-v1-tfrecord"
    # a truncated record is an error naming the file and the offset
    path = tmp_path / "validation" / "segment-2_with_camera_labels.tfrecord"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(DatasetError, match=r"segment-2_with_camera_labels.tfrecord: truncated TFRecord at offset"):
        Waymo(str(tmp_path), {"format": "publisher", "prepared": str(tmp_path / "p")}).prepare()


def test_waymo_v2_names_the_missing_extra(tmp_path, monkeypatch):
    pytest.importorskip("pyarrow")
    write_waymo_v2(tmp_path, waymo_scene(n_frames=1), "training")
    import builtins

    real = builtins.__import__

    def no_pyarrow(name, *a, **k):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    with pytest.raises(DatasetError, match=r"pip install 'uncle-bench\[waymo\]'"):
        Waymo(str(tmp_path), {"format": "publisher"}).prepare()
