"""Tests of uncle_bench.pose.PoseNet."""

from __future__ import annotations

import pytest
import torch

from uncle_bench.ops.pose import PoseNet


def test_parameter_count_matches_official():
    assert sum(p.numel() for p in PoseNet().parameters()) == 1_587_776
    assert sum(p.numel() for p in PoseNet("euler", "leaky_relu").parameters()) == 1_587_776


@pytest.mark.parametrize("rotation", ["axis", "euler"])
@pytest.mark.parametrize("activation", ["relu", "leaky_relu"])
def test_output_is_rigid_transform(rotation, activation):
    torch.manual_seed(0)
    net = PoseNet(rotation=rotation, activation=activation)
    image_t, image_tau = torch.rand(3, 3, 40, 56), torch.rand(3, 3, 40, 56)
    pose = net(image_t, image_tau)
    assert pose.shape == (3, 4, 4)
    assert torch.equal(pose[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(3, 4))
    r = pose[:, :3, :3]
    assert torch.allclose(r @ r.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(r), torch.ones(3), atol=1e-5)
    # Output scale 0.01: near the identity at initialisation, but not exactly it.
    vector = net.forward_vector(image_t, image_tau)
    assert vector.shape == (3, 6)
    assert 0 < vector.abs().max() < 1.0
    assert torch.allclose(pose[:, :3, 3], vector[:, 3:])


def test_structure_and_eval_batch_one():
    net = PoseNet()
    convs = [m for m in net.encoder if isinstance(m, torch.nn.Conv2d)]
    assert [c.kernel_size[0] for c in convs] == [7, 5, 3, 3, 3, 3, 3]
    assert [c.out_channels for c in convs] == [16, 32, 64, 128, 256, 256, 256]
    assert all(c.stride == (2, 2) and c.bias is None for c in convs)
    assert net.decoder.out_channels == 6 and net.decoder.bias is None
    net.eval()
    with torch.no_grad():
        assert net(torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)).shape == (1, 4, 4)


def test_gradients_flow():
    net = PoseNet()
    pose = net(torch.rand(2, 3, 32, 48), torch.rand(2, 3, 32, 48))
    pose[:, :3, :].sum().backward()
    assert net.decoder.weight.grad.abs().sum() > 0
    assert net.encoder[0].weight.grad.abs().sum() > 0


def test_rejects_unknown_options():
    with pytest.raises(ValueError):
        PoseNet(rotation="quaternion")
    with pytest.raises(ValueError):
        PoseNet(activation="elu")
