"""Importing checkpoints saved by the official code.

The fixture ``fixtures/official_state_dict_layouts.json`` lists, per checkpoint dict key, the
official tensor names and shapes in file order (as the official classes instantiate them). The
tests write checkpoints with exactly those names the way the official ``save_model`` does
(``torch.save`` of ``{'train_step', '<optimizer key>', '<module>_state_dict', ...}``), import
them, and compare with a model loaded *positionally* (official file order = our module order, an
independent path that does not use the name mapping).
"""

from __future__ import annotations

import ast
import json
import warnings
from pathlib import Path

import pytest
import torch

from helpers import assert_same_outputs
from uncle_bench.api import get_registry
from uncle_bench_plugins.models import build_fusionnet, build_kbnet, build_voiced, official_import
from uncle_bench_plugins.models.fusionnet import ScaffNetInitWarning
from uncle_bench_plugins.models.official_import import (
    OfficialCheckpointError,
    export_official_checkpoint,
    import_official_checkpoint,
    official_layout,
    official_state_dict,
    submodule,
)
from uncle_bench_plugins.models.scaffnet import ScaffNet, load_scaffnet_weights

LAYOUTS = json.loads(
    (Path(__file__).parent / "fixtures" / "official_state_dict_layouts.json").read_text()
)
BUILDERS = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}
OPTIMIZER_KEY = {
    "voiced": "optimizer_state_dict",
    "fusionnet": "fusionnet_optimizer_state_dict",
    "kbnet": "optimizer_state_dict",
}
CASES = [("voiced", "indoor"), ("fusionnet", "outdoor"), ("kbnet", "indoor"), ("kbnet", "outdoor")]


def depth_layout(name, setting):
    return LAYOUTS[f"kbnet_{setting}"] if name == "kbnet" else LAYOUTS[name]


def pose_layout(name):
    return LAYOUTS["posenet_resnet18"] if name == "kbnet" else LAYOUTS["posenet"]


def random_state(entries, generator):
    state = {}
    for key, shape in entries:
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(11, dtype=torch.long)
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=generator) + 0.5
        elif key.endswith("running_mean") or key.endswith("bias"):
            state[key] = 0.1 * torch.randn(shape, generator=generator)
        elif len(shape) == 1:  # batch-norm weight
            state[key] = torch.rand(shape, generator=generator) + 0.5
        else:
            fan_in = max(1, int(torch.tensor(shape[1:]).prod()))
            state[key] = torch.randn(shape, generator=generator) * (1.0 / fan_in) ** 0.5
    return state


def write_official(tmp_path, name, setting, seed=0):
    """Official-format depth and pose files with random tensors of the documented layout."""
    g = torch.Generator().manual_seed(seed)
    depth = {"train_step": 5000, OPTIMIZER_KEY[name]: {"state": {}, "param_groups": []}}
    for file_key, entries in depth_layout(name, setting).items():
        depth[file_key] = random_state(entries, g)
    pose = {"train_step": 5000, "optimizer_state_dict": {"state": {}, "param_groups": []}}
    for file_key, entries in pose_layout(name).items():
        pose[file_key] = random_state(entries, g)
    depth_path, pose_path = tmp_path / f"{name}-5000.pth", tmp_path / "posenet-5000.pth"
    torch.save(depth, depth_path)
    torch.save(pose, pose_path)
    return depth_path, pose_path, depth, pose


def build(name, setting):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScaffNetInitWarning)
        return BUILDERS[name](setting)


def load_positionally(model, depth, pose):
    """Assign the official tensors by position (file order) within each sub-network."""
    layout = official_layout(model)
    for parts, payload in [(layout.depth, depth), (layout.pose, pose)]:
        for part in parts:
            target = part.module(model)
            ours = target.state_dict()
            theirs = list(payload[part.file_key].values())
            assert len(ours) == len(theirs), part.file_key
            mapped = {}
            for (key, tensor), value in zip(ours.items(), theirs):
                assert tuple(tensor.shape) == tuple(value.shape), (part.file_key, key)
                mapped[key] = value
            target.load_state_dict(mapped)


def inputs(h=48, w=64, n=2, far=7.0):
    g = torch.Generator().manual_seed(3)
    image = torch.rand(n, 3, h, w, generator=g)
    sparse = torch.zeros(n, 1, h, w)
    mask = torch.rand(n, 1, h, w, generator=g) < 0.05
    sparse[mask] = torch.rand(int(mask.sum()), generator=g) * far + 0.5
    k = torch.tensor([[0.8 * w, 0.0, w / 2], [0.0, 0.8 * w, h / 2], [0.0, 0.0, 1.0]]).repeat(
        n, 1, 1
    )
    return image, sparse, (sparse > 0).float(), k


@pytest.mark.parametrize("name,setting", CASES)
def test_name_mapping_reproduces_official_layout(name, setting):
    model = build(name, setting)
    layout = official_layout(model)
    assert layout.optimizer_key == OPTIMIZER_KEY[name]
    for layouts, parts in (
        (depth_layout(name, setting), layout.depth),
        (pose_layout(name), layout.pose),
    ):
        assert sorted(layouts) == sorted(part.file_key for part in parts)
        for part in parts:
            ours = official_state_dict(part.module(model), part.rules)
            expected = [(k, list(s)) for k, s in layouts[part.file_key]]
            assert [(k, list(v.shape)) for k, v in ours.items()] == expected, part.file_key


@pytest.mark.parametrize("name,setting", CASES)
def test_import_equals_positional_load(name, setting, tmp_path):
    depth_path, pose_path, depth, pose = write_official(tmp_path, name, setting)
    imported = import_official_checkpoint(name, [depth_path, pose_path], setting)
    assert not imported.training
    assert imported.import_info["train_step"] == 5000
    direct = build(name, setting)
    load_positionally(direct, depth, pose)
    direct.eval()
    image, sparse, validity, k = inputs(far=7.0 if setting == "indoor" else 60.0)
    other = torch.rand_like(image)
    with torch.no_grad():
        a = imported.forward_depth(image, sparse, validity, k)
        b = direct.forward_depth(image, sparse, validity, k)
        assert torch.equal(a, b)
        assert torch.equal(imported.forward_pose(image, other), direct.forward_pose(image, other))
    for ours, theirs in zip(imported.state_dict().values(), direct.state_dict().values()):
        assert torch.equal(ours, theirs)


def test_fusionnet_import_carries_the_scaffnet_prior(tmp_path):
    depth_path, _, depth, _ = write_official(tmp_path, "fusionnet", "indoor")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScaffNetInitWarning)
        with pytest.warns(UserWarning, match="pose"):
            model = import_official_checkpoint("fusionnet", depth_path, "indoor")
    assert "official" in model.describe()["config"]["scaffnet"]["weights"]
    standalone = ScaffNet(0.1, 10.0).eval()
    assert load_scaffnet_weights(standalone, depth_path)["format"] == "official"
    _, sparse, _, _ = inputs()
    with torch.no_grad():
        assert torch.equal(standalone(sparse), model.prior_net(sparse))
    assert torch.equal(
        submodule(model, "prior_net.encoder").stage1[0].bn.running_var,
        depth["scaffnet_encoder_state_dict"]["conv1.batch_norm.running_var"],
    )


@pytest.mark.parametrize(
    "name,setting", [("voiced", "outdoor"), ("kbnet", "indoor"), ("fusionnet", "indoor")]
)
def test_export_import_round_trip(name, setting, tmp_path):
    torch.manual_seed(4)
    model = build(name, setting).eval()
    export_official_checkpoint(model, tmp_path / "d.pth", tmp_path / "p.pth", step=42)
    back = import_official_checkpoint(name, [tmp_path / "d.pth", tmp_path / "p.pth"], setting)
    assert back.import_info["train_step"] == 42
    image, sparse, validity, k = inputs()
    assert_same_outputs(model, back, image, sparse, validity, k)


def test_missing_tensor_is_named(tmp_path):
    depth_path, pose_path, depth, _ = write_official(tmp_path, "voiced", "indoor")
    del depth["decoder_state_dict"]["deconv2.conv.conv.weight"]
    torch.save(depth, depth_path)
    with pytest.raises(
        OfficialCheckpointError,
        match=r"'decoder_state_dict'.*missing tensor 'deconv2\.conv\.conv\.weight'",
    ):
        import_official_checkpoint("voiced", [depth_path, pose_path], "indoor")


def test_misshaped_tensor_is_named(tmp_path):
    depth_path, pose_path, _, pose = write_official(tmp_path, "kbnet", "indoor")
    pose["encoder_state_dict"]["blocks3.1.conv2.conv.weight"] = torch.zeros(64, 64, 1, 1)
    torch.save(pose, pose_path)
    with pytest.raises(
        OfficialCheckpointError,
        match=r"tensor 'blocks3\.1\.conv2\.conv\.weight' has shape \[64, 64, 1, 1\], expected \[64, 64, 3, 3\]",
    ):
        import_official_checkpoint("kbnet", [depth_path, pose_path], "indoor")


def test_wrong_setting_kbnet_checkpoint_says_so(tmp_path):
    depth_path, _, _, _ = write_official(tmp_path, "kbnet", "outdoor")
    with pytest.raises(
        OfficialCheckpointError, match=r"pool_convs\.0\.conv\.weight.*outdoor checkpoint"
    ):
        import_official_checkpoint("kbnet", depth_path, "indoor")


def test_unexpected_tensor_and_missing_dict_are_named(tmp_path):
    depth_path, pose_path, depth, _ = write_official(tmp_path, "fusionnet", "indoor")
    depth["fusionnet_decoder_state_dict"]["deconv9.conv.conv.weight"] = torch.zeros(1)
    torch.save(depth, depth_path)
    with pytest.raises(
        OfficialCheckpointError, match=r"unexpected tensor 'deconv9\.conv\.conv\.weight'"
    ):
        import_official_checkpoint("fusionnet", [depth_path, pose_path], "indoor")
    del depth["scaffnet_encoder_state_dict"]
    torch.save(depth, depth_path)
    with pytest.raises(OfficialCheckpointError, match="scaffnet_encoder_state_dict"):
        import_official_checkpoint("fusionnet", [depth_path, pose_path], "indoor")
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        import_official_checkpoint("kbnet", tmp_path / "nope.pth", "indoor")
    with pytest.raises(ValueError, match="enet"):
        import_official_checkpoint("enet", depth_path, "indoor")


def test_data_parallel_prefix_is_accepted(tmp_path):
    depth_path, pose_path, depth, _ = write_official(tmp_path, "kbnet", "outdoor")
    reference = import_official_checkpoint("kbnet", [depth_path, pose_path], "outdoor")
    depth["encoder_state_dict"] = {f"module.{k}": v for k, v in depth["encoder_state_dict"].items()}
    torch.save(depth, depth_path)
    prefixed = import_official_checkpoint("kbnet", [depth_path, pose_path], "outdoor")
    for a, b in zip(reference.state_dict().values(), prefixed.state_dict().values()):
        assert torch.equal(a, b)


def test_a_model_without_an_official_layout_is_named(tmp_path):
    depth_path, _, _, _ = write_official(tmp_path, "voiced", "indoor")
    with pytest.raises(ValueError, match="model 'scaffold-unet' has no official checkpoint layout"):
        import_official_checkpoint("scaffold-unet", depth_path, "indoor")
    model = get_registry().model("scaffold-unet")("indoor")
    with pytest.raises(ValueError, match="model 'scaffold-unet' has no official checkpoint layout"):
        export_official_checkpoint(model, tmp_path / "d.pth")


def test_the_generic_module_imports_no_model():
    """The name rules and layouts live with the models; official_import knows none of them."""
    tree = ast.parse(Path(official_import.__file__).read_text())
    relative = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level > 0]
    assert relative == []
