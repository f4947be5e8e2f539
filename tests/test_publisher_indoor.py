"""VOID, ScanNet (.sens) and NYUv2 (labeled .mat + raw dumps) read from fixture trees in their
publishers' formats: depths in metres, K, crops, triplet order, validity, poses and errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from publisher_fixtures import (
    VOID_K,
    frame_colour,
    write_nyu,
    write_scannet,
    write_void,
)

from uncle_bench.api.testing import check_dataset
from uncle_bench_plugins.datasets.publisher import VOID, NYUv2, ScanNet
from uncle_bench_plugins.datasets.publisher.base import DatasetError
from uncle_bench_plugins.datasets.publisher.nyu_v2 import project_to_rgb, raw_to_metres


def _near(t: torch.Tensor, f: int, tol: int = 0, y: int = 0, x: int = 0) -> bool:
    colour = [int(v) for v in (t[:, y, x] * 255).round()]
    return max(abs(a - b) for a, b in zip(colour, frame_colour(f))) <= tol


# -- VOID -----------------------------------------------------------------------------------


def test_void_too_short_for_triplets(tmp_path):
    write_void(tmp_path, n_train=45)  # 45 - 30 skipped = 15 frames: no t +- 10 triplet
    with pytest.raises(DatasetError, match=r"dataset 'void': no train samples found"):
        VOID(str(tmp_path), {"format": "publisher"}).prepare()


def test_void_triplets_validity_and_poses(tmp_path):
    wrote = write_void(tmp_path, n_train=55)
    ad = VOID(str(tmp_path), {"format": "publisher"})
    # 55 frames, the first 30 skipped: 25 left, centres 10..14 (t +- 10 inside) -> 5 triplets
    assert ad.num_train() == 5
    s = ad.train_sample(0)
    assert _near(s.prev, 30) and _near(s.image, 40) and _near(s.next, 50)
    key = ad.entry("train", 0)["image"]
    valid = wrote["validity"][key]
    expected = np.where(valid, wrote["sparse"][key], 0.0)
    assert torch.equal(s.sparse_depth[0], torch.from_numpy(expected).float())  # invalid points removed
    assert torch.allclose(s.intrinsics, torch.from_numpy(VOID_K).float())
    # camera moves +0.01 m in x per frame (camera->world): g_{t-10,t} maps x to x + 0.1
    assert torch.allclose(s.pose_prev @ torch.tensor([0.0, 0, 1, 1]), torch.tensor([0.1, 0, 1, 1]), atol=1e-5)
    e = ad.inspect_sample("test", 2)
    key = ad.entry("test", 2)["image"]
    assert np.array_equal(e["ground_truth"], wrote["gt"][key].astype(np.float32))
    assert np.array_equal(e["validity"], wrote["validity"][key].astype(np.uint8))
    check_dataset(VOID, root=str(tmp_path), options={"format": "publisher"})


def test_void_lists_of_different_lengths_are_an_error(tmp_path):
    write_void(tmp_path, n_train=12)
    lst = tmp_path / "void_1500" / "train_sparse_depth.txt"
    lst.write_text("\n".join(lst.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(DatasetError, match=r"train_sparse_depth.txt has 11 lines, .*train_image.txt has 12"):
        VOID(str(tmp_path), {"format": "publisher"}).prepare()
    (tmp_path / "void_1500" / "train_image.txt").unlink()
    with pytest.raises(DatasetError, match=r"list .*train_image.txt not found"):
        VOID(str(tmp_path), {"format": "publisher"}).prepare()


def test_void_intrinsics_of_the_wrong_shape(tmp_path):
    write_void(tmp_path, n_train=55)
    np.savetxt(tmp_path / "void_1500/data/classroom6/K.txt", np.eye(2))
    ad = VOID(str(tmp_path), {"format": "publisher"})
    with pytest.raises(DatasetError, match=r"classroom6/K.txt: intrinsics hold 4 numbers; expected a 3x3"):
        ad.eval_sample(0)


# -- ScanNet --------------------------------------------------------------------------------


def test_scannet_sens_stream(tmp_path):
    wrote = write_scannet(tmp_path, n_frames=5)
    ad = ScanNet(str(tmp_path), {"format": "publisher", "train_subsample": 1, "test_subsample": 2,
                                 "min_points_train": 10, "min_points_test": 10})
    ad.prepare()
    assert ad.num_train() == 3 and ad.num_eval() == 3  # centres 1..3; test frames 0, 2, 4
    s = ad.train_sample(0)
    assert tuple(s.image.shape) == (3, 448, 608)
    # the coloured 40x80 block, resized 1296x968 -> 640x480 and cropped by 16: rows 0..3 in view
    assert _near(s.prev, 0, 12, 1, 1) and _near(s.image, 1, 12, 1, 1) and _near(s.next, 2, 12, 1, 1)
    assert not _near(s.prev, 1, 12, 1, 1)
    k = wrote["K"].astype(np.float64).copy()
    k[0] *= 640 / 1296
    k[1] *= 480 / 968
    k[0, 2] -= 16
    k[1, 2] -= 16
    assert torch.allclose(s.intrinsics, torch.from_numpy(k).float(), atol=1e-4)
    gt = ad.inspect_sample("train", 0)["ground_truth"]
    mm = wrote["depth_mm"][("scene0000_00", 1)][16:464, 16:624]
    assert np.allclose(gt, mm / 1000.0, atol=1e-6)  # depth_shift 1000
    sparse = s.sparse_depth[0].numpy()
    on = sparse > 0
    assert 100 < on.sum() <= 1500 and np.allclose(sparse[on], gt[on], atol=2e-3)
    assert not on[:, :84].any()  # the depth holes (first 100 columns, 16 cropped) get no points
    # the camera moves 0.05 m in z per frame (camera->world)
    assert torch.allclose(s.pose_prev @ torch.tensor([0.0, 0, 1, 1]), torch.tensor([0, 0, 1.05, 1]), atol=1e-5)
    assert ad.entry("test", 1)["key"] == "scene0707_00/000002"
    check_dataset(ScanNet, root=str(tmp_path), options={"format": "publisher", "train_subsample": 1,
                                                        "min_points_train": 10, "min_points_test": 10})


def test_scannet_truncated_sens_names_the_file(tmp_path):
    write_scannet(tmp_path, n_frames=3)
    path = tmp_path / "scans/scene0000_00/scene0000_00.sens"
    path.write_bytes(path.read_bytes()[:-5000])
    with pytest.raises(DatasetError, match=r"scene0000_00.sens: truncated .sens file: frame 2"):
        ScanNet(str(tmp_path), {"format": "publisher"}).prepare()
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(DatasetError, match=r"scene0000_00.sens: truncated .sens file"):
        ScanNet(str(tmp_path), {"format": "publisher"}).prepare()


def test_scannet_skips_a_truncated_sens_when_asked(tmp_path):
    write_scannet(tmp_path, train=("scene0000_00", "scene0001_00"), n_frames=3)
    path = tmp_path / "scans/scene0001_00/scene0001_00.sens"
    path.write_bytes(path.read_bytes()[:-5000])
    ad = ScanNet(str(tmp_path), {"format": "publisher", "on_bad_sample": "skip",
                                 "train_subsample": 1, "min_points_train": 10, "min_points_test": 10})
    ad.prepare()
    assert {ad.entry("train", i)["sens"] for i in range(ad.num_train())} == {"scans/scene0000_00/scene0000_00.sens"}
    [skipped] = [s for s in ad.manifest["skipped"] if "truncated" in s["reason"]]
    assert skipped["path"] == str(path) and "frame 2" in skipped["reason"]


def test_scannet_drops_frames_with_too_few_points(tmp_path):
    write_scannet(tmp_path, n_frames=4)
    ad = ScanNet(str(tmp_path), {"format": "publisher", "train_subsample": 1, "test_subsample": 1,
                                 "min_points_train": 1501, "min_points_test": 10})
    with pytest.raises(DatasetError, match=r"no train samples found"):
        ad.prepare()


# -- NYUv2 ----------------------------------------------------------------------------------


def test_nyu_labeled_mat_and_raw_dumps(tmp_path):
    pytest.importorskip("h5py")
    wrote = write_nyu(tmp_path, n_raw=24)
    ad = NYUv2(str(tmp_path), {"format": "publisher", "min_points": 500})
    ad.prepare()
    assert ad.num_eval() == 2  # testNdxs 2, 4 (1-based)
    e = ad.eval_sample(1)
    assert e.key == "eval/labeled/0004"
    img = wrote["images"][3][32:448, 32:608]
    assert np.array_equal(ad.inspect_sample("test", 1)["image"], img)  # the transposed layout read right
    assert torch.allclose(e.ground_truth[0], torch.from_numpy(wrote["depths"][3][32:448, 32:608]))
    k = torch.tensor([[518.8579, 0, 325.5824 - 32], [0, 519.4696, 253.7362 - 32], [0, 0, 1]])
    assert torch.allclose(e.intrinsics, k)
    sparse = e.sparse_depth[0]
    on = sparse > 0
    assert 1100 <= int(on.sum()) <= 1500  # 1,500 k-means centres (a few may coincide)
    assert torch.allclose(sparse[on], e.ground_truth[0][on], atol=2e-3)
    # raw: 24 synchronised frames, t +- 10 -> centres 10..13
    assert ad.num_train() == 4
    s = ad.train_sample(0)
    assert _near(s.prev, 0, 0, 0, 0) is False  # the frame colour block is cropped away ...
    full = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in
            sorted((tmp_path / wrote["scene"]).glob("r-*.ppm"))]
    for t, frame in ((s.prev, 0), (s.image, 10), (s.next, 20)):  # ... so compare whole frames
        assert np.array_equal((t.permute(1, 2, 0) * 255).round().byte().numpy(), full[frame][32:448, 32:608])
    gt = ad.inspect_sample("train", 0)["ground_truth"]
    expected = project_to_rgb(raw_to_metres(wrote["raw"][10]))[32:448, 32:608]
    assert np.array_equal(gt, expected)
    assert 0.91 < gt[gt > 0].min() and gt.max() < 1.92  # 351.3 / (1092.5 - raw), raw 710..909
    check_dataset(NYUv2, root=str(tmp_path), options={"format": "publisher", "min_points": 500})


def test_nyu_raw_depth_conversion_and_projection():
    raw = np.array([[2047, 0, 700, 1000]], np.uint16)
    assert np.allclose(raw_to_metres(raw), [[0, 0, 351.3 / 392.5, 351.3 / 92.5]])
    depth = np.zeros((480, 640))
    depth[238, 313] = 2.0  # on the depth camera's principal point
    out = project_to_rgb(depth)
    y, x = np.argwhere(out > 0)[0]
    # the toolbox's algebra, literally: R = -reshape(list, 3, 3) (column-major), R = inv(R'),
    # p = R X + t, pixel = f p / p_z + c
    listed = [9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03,
              -5.0359919480810989e-03, 9.9998051861143999e-01, -3.6879781309514218e-03,
              -4.3196624923060242e-03, 3.6662365748484798e-03, 9.9998394948385538e-01]
    rot = np.linalg.inv((-np.reshape(listed, (3, 3), order="F")).T)
    X = np.array([(313 - 313.04475870804731) * 2 / 582.62448167737955,
                  (238 - 238.44389626620386) * 2 / 582.69103270988637, 2.0])
    p = rot @ X + np.array([2.5031875059141302e-02, 6.6238747008330102e-04, -2.9342312935846411e-04])
    assert x == round(518.8579 * p[0] / p[2] + 325.5824) and y == round(519.4696 * p[1] / p[2] + 253.7362)
    assert out[y, x] == pytest.approx(abs(p[2]), abs=1e-5)


def test_nyu_errors(tmp_path):
    pytest.importorskip("h5py")
    write_nyu(tmp_path, n_raw=0)
    (tmp_path / "splits.mat").unlink()
    with pytest.raises(DatasetError, match=r"NYUv2 splits file not found: .*splits.mat"):
        NYUv2(str(tmp_path), {"format": "publisher"}).prepare()
    (tmp_path / "nyu_depth_v2_labeled.mat").write_bytes(b"not hdf5")
    with pytest.raises(DatasetError, match=r"nyu_depth_v2_labeled.mat: not an HDF5"):
        NYUv2(str(tmp_path), {"format": "publisher"})._labeled()
