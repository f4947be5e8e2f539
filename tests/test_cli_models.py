"""Model commands: info, import-checkpoint (plugin-registered), predict on user files."""

import json

import cv2
import numpy as np
import torch
from typer.testing import CliRunner

from uncle_bench.cli import CORE_COMMANDS, add_plugin_commands, app
from uncle_bench.plugins import get_registry
from uncle_bench_plugins.models.official_import import export_official_checkpoint

runner = CliRunner()
add_plugin_commands(app)


def test_info_prints_the_official_parameter_counts():
    out = runner.invoke(app, ["info", "model", "kbnet", "--setting", "outdoor", "--json"])
    assert out.exit_code == 0, out.stdout
    data = json.loads(out.stdout)
    assert data["depth_parameters"] == 6_957_780 and data["pose_parameters"] == 4_063_104
    assert data["setting"] == "outdoor"
    bad = runner.invoke(app, ["info", "model", "kbnett"])
    assert bad.exit_code == 2 and "Did you mean 'kbnet'" in bad.stderr


def test_plugin_commands_are_registered_and_do_not_shadow_core_ones():
    names = {c.name for c in app.registered_commands}
    assert {"import-checkpoint", "pretrain-scaffnet"} <= names
    assert not set(get_registry().names("commands")) & CORE_COMMANDS


def test_import_official_checkpoint_then_predict_on_png_files(tmp_path):
    torch.manual_seed(0)
    model = get_registry().model("kbnet")("indoor")
    depth_ckpt, pose_ckpt = tmp_path / "kbnet-official.pth", tmp_path / "posenet-official.pth"
    export_official_checkpoint(model, depth_ckpt, pose_ckpt)
    ours = tmp_path / "kbnet.pt"
    out = runner.invoke(app, ["import-checkpoint", "--model", "kbnet", "--setting", "indoor",
                              "--out", str(ours), str(depth_ckpt), str(pose_ckpt)])
    assert out.exit_code == 0, out.stdout + out.stderr
    assert "6,957,764 depth" in out.stdout

    h, w = 48, 64
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    sparse = np.zeros((h, w), np.uint16)
    ys, xs = rng.integers(0, h, 60), rng.integers(0, w, 60)
    sparse[ys, xs] = (rng.uniform(1, 4, 60) * 256).astype(np.uint16)
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]], np.float32)
    cv2.imwrite(str(tmp_path / "image.png"), image[..., ::-1].copy())
    cv2.imwrite(str(tmp_path / "sparse.png"), sparse)
    np.savetxt(tmp_path / "K.txt", K)
    npy = tmp_path / "depth.npy"
    out = runner.invoke(app, ["predict", "--model", "kbnet", "--checkpoint", str(ours), "--image", str(tmp_path / "image.png"),
                              "--sparse-depth", str(tmp_path / "sparse.png"), "--intrinsics", str(tmp_path / "K.txt"), "--out", str(npy)])
    assert out.exit_code == 0, out.stdout + out.stderr
    depth = np.load(npy)
    assert depth.shape == (h, w) and depth.dtype == np.float32
    model.eval()
    with torch.no_grad():
        s = torch.from_numpy(sparse.astype(np.float32) / 256)[None, None]
        expected = model.forward_depth(torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255, s, (s > 0).float(), torch.from_numpy(K)[None])
    np.testing.assert_allclose(depth, expected[0, 0].numpy(), rtol=1e-4, atol=1e-4)
    png = tmp_path / "depth.png"
    runner.invoke(app, ["predict", "--model", "kbnet", "--checkpoint", str(ours), "--image", str(tmp_path / "image.png"),
                        "--sparse-depth", str(tmp_path / "sparse.png"), "--intrinsics", str(tmp_path / "K.txt"), "--out", str(png)])
    stored = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint16
    np.testing.assert_allclose(stored / 256.0, depth, atol=1 / 256)


def test_import_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.pth"
    torch.save({"train_step": 0}, bad)
    out = runner.invoke(app, ["import-checkpoint", "--model", "kbnet", str(bad)])
    assert out.exit_code == 2 and "bad.pth" in out.stderr
