"""Per-setting loss weights and the normalised smoothness targets (issue 12)."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from uncle_bench.engine.config import PRESETS, build_config
from uncle_bench.interfaces import Batch
from uncle_bench.ops.losses import (
    LossWeights,
    smoothness_loss,
    smoothness_target,
    unsupervised_loss,
)


class FixedModel:
    """A model of one setting that predicts a fixed depth map."""

    def __init__(self, depth: torch.Tensor, setting: str):
        self.depth, self.setting, self.max_depth = depth, setting, 100.0

    def forward_depth(self, *inputs):
        return self.depth

    def extra_losses(self, *inputs):
        return {}


def _batch(n=2, h=12, w=16):
    g = torch.Generator().manual_seed(5)
    image = torch.rand(n, 3, h, w, generator=g)
    sparse = (torch.rand(n, 1, h, w, generator=g) * 20 + 2) * (torch.rand(n, 1, h, w, generator=g) < 0.2)
    eye = torch.eye(4).expand(n, 4, 4).clone()
    K = torch.tensor([[10.0, 0, w / 2], [0, 10.0, h / 2], [0, 0, 1]]).expand(n, 3, 3).clone()
    return Batch(image=image, prev=image.flip(-1), next=image.flip(-2), sparse_depth=sparse,
                 validity=(sparse > 0).float(), intrinsics=K, pose_prev=eye, pose_next=eye)


def test_per_setting_replaces_the_named_weights_for_that_setting_only():
    w = LossWeights(w_smoothness=0.1, per_setting={"outdoor": {"w_smoothness": 0.5,
                                                               "smoothness": "mean_normalised_inverse"}})
    out = w.for_setting("outdoor")
    assert (out.w_smoothness, out.smoothness, out.per_setting) == (0.5, "mean_normalised_inverse", {})
    assert w.for_setting("indoor") is w and w.for_setting(None) is w
    depth = torch.rand(2, 1, 12, 16, generator=torch.Generator().manual_seed(1)) * 30 + 2
    batch = _batch()
    _, outdoor, _ = unsupervised_loss(FixedModel(depth, "outdoor"), batch, w, pose_source="dataset")
    _, indoor, _ = unsupervised_loss(FixedModel(depth, "indoor"), batch, w, pose_source="dataset")
    image = batch.image
    assert torch.allclose(indoor["smoothness"], 0.1 * smoothness_loss(depth, image))
    expected = 0.5 * smoothness_loss(smoothness_target(depth, "mean_normalised_inverse"), image)
    assert torch.allclose(outdoor["smoothness"], expected)
    assert torch.equal(outdoor["color"], indoor["color"])


def test_defaults_serialise_as_before_so_stage_keys_do_not_change():
    assert LossWeights(w_smoothness=0.1).model_dump() == {
        "w_color": 0.15, "w_structure": 0.95, "w_sparse_depth": 2.0, "w_smoothness": 0.1}
    dumped = LossWeights(per_setting={"outdoor": {"w_smoothness": 1.0}}).model_dump()
    assert dumped["per_setting"] == {"outdoor": {"w_smoothness": 1.0}}
    assert "per_setting" not in build_config(preset="paper", overrides={
        "model": "scaffold-unet", "sequence": "synthetic-kitti-waymo-vkitti"}).loss.model_dump()


@pytest.mark.parametrize("bad, fragment", [
    ({"outdoor": {"w_smoothnes": 1.0}}, "per_setting.outdoor: w_smoothnes"),
    ({"outdoor": {"w_smoothness": -1.0}}, "per_setting.outdoor: w_smoothness"),
    ({"outdoor": {"smoothness": "log"}}, "per_setting.outdoor: smoothness"),
    ({"underwater": {}}, "underwater"),
])
def test_bad_per_setting_values_name_the_field(bad, fragment):
    with pytest.raises(ValidationError, match=fragment.replace(".", r"\.")):
        LossWeights(per_setting=bad)


def test_normalised_targets_are_scale_free_and_inverse_damps_far_differences():
    g = torch.Generator().manual_seed(2)
    depth = torch.rand(2, 1, 8, 8, generator=g) * 10 + 1
    image = torch.rand(2, 3, 8, 8, generator=g)
    for target in ("mean_normalised", "mean_normalised_inverse"):
        a = smoothness_loss(smoothness_target(depth, target), image)
        b = smoothness_loss(smoothness_target(7.0 * depth, target), image)
        assert torch.isclose(a, b, rtol=1e-5)
    assert torch.equal(smoothness_target(depth, "metric"), depth)
    flat = torch.full((1, 1, 4, 4), 3.0)
    assert torch.allclose(smoothness_target(flat, "mean_normalised"), torch.ones_like(flat))
    # a 10 m step at 5 m and at 60 m: the same in metres, ~6.5x apart in normalised inverse depth
    near, far = torch.full((1, 1, 4, 8), 5.0), torch.full((1, 1, 4, 8), 60.0)
    near[..., 4:] += 10.0
    far[..., 4:] += 10.0
    plain = torch.zeros(1, 3, 4, 8)
    assert torch.isclose(smoothness_loss(near, plain), smoothness_loss(far, plain))
    inverse = {k: smoothness_loss(smoothness_target(d, "mean_normalised_inverse"), plain)
               for k, d in (("near", near), ("far", far))}
    assert inverse["near"] > 5 * inverse["far"]
    with pytest.raises(ValueError, match="smoothness target"):
        smoothness_target(depth, "log")


def test_the_quick_preset_keeps_the_indoor_loss_and_the_paper_preset_the_official_one():
    quick = LossWeights(**PRESETS["quick"]["loss"])
    assert quick.for_setting("indoor").w_smoothness == 0.1
    assert quick.for_setting("indoor").smoothness == "metric"
    paper = build_config(preset="paper", overrides={"model": "kbnet", "sequence": "kitti-waymo-vkitti"}).loss
    assert paper.for_setting("outdoor") == paper and paper.smoothness == "metric" and paper.variant == "official"
