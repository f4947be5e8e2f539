"""Real-dataset adapters read the common UnCLe file-list format (fixtures written here)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from uncle_bench_plugins.datasets.file_lists import KITTI, VOID, NYUv2, read_depth

H, W = 6, 8


def write_dataset(root: Path, train_dir: str, eval_dir: str, names: dict[str, str], n=2):
    rng = np.random.default_rng(0)
    (root / "data").mkdir(parents=True, exist_ok=True)
    lists = {k: [] for k in names}
    K = np.array([[5.0, 0, 4], [0, 5.0, 3], [0, 0, 1]], np.float32)
    np.save(root / "data/K.npy", K)
    for i in range(n):
        triplet = rng.integers(0, 255, (H, 3 * W, 3), dtype=np.uint8)
        cv2.imwrite(str(root / f"data/triplet{i}.png"), triplet[..., ::-1])
        single = triplet[:, W : 2 * W]
        cv2.imwrite(str(root / f"data/image{i}.png"), single[..., ::-1].copy())
        depth = np.zeros((H, W), np.uint16)
        depth[1, 2] = int(2.5 * 256)
        depth[4, 5] = int(1.25 * 256)
        cv2.imwrite(str(root / f"data/sparse{i}.png"), depth)
        gt = np.full((H, W), int(3.0 * 256), np.uint16)
        cv2.imwrite(str(root / f"data/gt{i}.png"), gt)
        lists["train_image"].append(f"data/triplet{i}.png")
        lists["train_sparse_depth"].append(f"data/sparse{i}.png")
        lists["train_intrinsics"].append("data/K.npy")
        lists["eval_image"].append(f"data/image{i}.png")
        lists["eval_sparse_depth"].append(f"data/sparse{i}.png")
        lists["eval_intrinsics"].append(str(root / "data/K.npy"))  # absolute paths work too
        lists["eval_ground_truth"].append(f"data/gt{i}.png")
    for role, rel in names.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lists[role]) + "\n")
    return triplet


def short_names(ds):
    out = {}
    for role in ("image", "sparse_depth", "intrinsics"):
        out[f"train_{role}"] = f"training/{ds}/{ds}_train_{role}.txt"
    for role in ("image", "sparse_depth", "intrinsics", "ground_truth"):
        out[f"eval_{role}"] = f"testing/{ds}/{ds}_test_{role}.txt"
    return out


def test_reads_triplets_depth_and_intrinsics(tmp_path):
    last = write_dataset(tmp_path, "", "", short_names("void"))
    ds = VOID(str(tmp_path))
    ds.prepare()
    assert ds.num_train() == 2 and ds.num_eval() == 2
    s = ds.train_sample(1)
    assert s.image.shape == (3, H, W) and s.prev.shape == (3, H, W)
    np.testing.assert_allclose(s.image.permute(1, 2, 0).numpy() * 255, last[:, W : 2 * W], atol=1e-3)
    np.testing.assert_allclose(s.next.permute(1, 2, 0).numpy() * 255, last[:, 2 * W :], atol=1e-3)
    assert s.sparse_depth[0, 1, 2] == pytest.approx(2.5) and s.sparse_depth[0, 4, 5] == pytest.approx(1.25)
    assert int((s.sparse_depth > 0).sum()) == 2
    assert torch.equal(s.intrinsics, torch.tensor([[5.0, 0, 4], [0, 5.0, 3], [0, 0, 1]]))
    e = ds.eval_sample(0)
    assert e.ground_truth.shape == (1, H, W) and float(e.ground_truth.mean()) == pytest.approx(3.0)
    assert ds.protocol.min_depth == 0.2 and ds.protocol.max_depth == 5.0


def test_setup_script_names_are_found_too(tmp_path):
    names = {f"train_{k}": f"training/nyu_v2/unsupervised/nyu_v2_train_{k}_corner.txt" for k in ("image", "sparse_depth", "intrinsics")}
    names.update({f"eval_{k}": f"testing/nyu_v2/nyu_v2_test_{k}_corner.txt" for k in ("image", "sparse_depth", "intrinsics", "ground_truth")})
    write_dataset(tmp_path, "", "", names)
    assert NYUv2(str(tmp_path), {"max_train": 1}).num_train() == 1


def test_missing_lists_and_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"dataset 'kitti': no train_image list under .*kitti_train_image.txt"):
        KITTI(str(tmp_path)).prepare()
    with pytest.raises(FileNotFoundError, match="data.datasets.kitti.root"):
        KITTI(None).prepare()
    with pytest.raises(ValueError, match="unknown option"):
        KITTI(str(tmp_path), {"max_trian": 3})
    write_dataset(tmp_path, "", "", short_names("void"))
    (tmp_path / "data/sparse1.png").unlink()
    with pytest.raises(ValueError, match="sparse depth file not found: .*sparse1.png"):
        VOID(str(tmp_path)).train_sample(1)
    bad = tmp_path / "rgb.png"
    cv2.imwrite(str(bad), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="single-channel 16-bit PNG"):
        read_depth(bad)


def test_kitti_protocol_is_the_official_bottom_crop():
    assert KITTI.protocol.crop == (240, 1216) and KITTI.protocol.max_depth == 100.0
    assert KITTI.train_crop == (320, 768)
