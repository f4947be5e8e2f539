"""The paper models' execution paths (the ``paths`` model option, ``plugins/models/settings.py``).

* Which path each phase takes: training mode the fast kernels, eval mode (evaluation, predict)
  the exact path, by default; either forced through ``paths`` (and KBNet's three kernels one by
  one); a bad value named.
* The resolved paths are part of a result's identity: the default paper-model configurations
  hash differently from those forcing the exact path and from the hashes they had before the
  option existed; scaffold-unet (no fast paths) keeps its hashes.
* An imported official checkpoint evaluates on the exact path bit for bit (against a positional
  load evaluated on the exact path), and not on the fast one.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from tests.test_official_import import BUILDERS, CASES, inputs, load_positionally, write_official
from uncle_bench.api import OptionsError
from uncle_bench.engine.config import build_config
from uncle_bench.engine.identity import untrained_key
from uncle_bench_plugins.models import build_fusionnet, build_kbnet, build_voiced, settings
from uncle_bench_plugins.models.kbnet import KBNetKernels
from uncle_bench_plugins.models.official_import import import_official_checkpoint

SEQUENCE = "synthetic-nyu_v2-scannet-void"
#: ``build_config(overrides={"model": NAME, "sequence": SEQUENCE}).hash()`` (and with
#: ``preset="quick"``) at the commit before the ``paths`` option (f4de862)
HASHES_BEFORE_PATHS = {
    ("kbnet", None): "ed3c6188bd00a05b905cb473ae3925fe06d1f39b14e214525444f2b7dd321615",
    ("kbnet", "quick"): "e52b875c704c5000c0abf882bda0e2d89484460e9dbe3b924dd387bbed8dadd8",
    ("voiced", None): "8aaf1911e846017856bfe18f9e2827887587b8d915d169cfa61c60a56975d54d",
    ("fusionnet", None): "b3a5e7c8b69822c82e44079b17a850ffc7861050962d63790750fe6ec747cfdd",
    ("scaffold-unet", None): "566da7bb201aa0d6eea2c162052e82a4ad8cb54e30f8943bc3986b3f988cb64d",
    ("scaffold-unet", "quick"): "0a9d1ec045b861ef6db84a08abfd19f1a2d9db849e6aa51cbdffd1190e89407d",
}


def _config(name, preset=None, **options):
    model = {"name": name, "options": options} if options else name
    return build_config(preset=preset, overrides={"model": model, "sequence": SEQUENCE})


# ------------------------------------------------------------------------------------------------
# the path of each phase
# ------------------------------------------------------------------------------------------------


def test_kbnet_trains_on_the_fast_kernels_and_evaluates_on_the_exact_path():
    net = build_kbnet("indoor").depth_net
    assert net.train().kernels() == KBNetKernels(True, True, True)
    assert net.eval().kernels() == KBNetKernels(False, False, False)


@pytest.mark.parametrize("paths,train,evaluation", [
    ({"train": "exact"}, False, False),
    ({"eval": "fast"}, True, True),
    ({"train": "exact", "eval": "fast"}, False, True),
])
def test_kbnet_paths_force_either_phase(paths, train, evaluation):
    net = build_kbnet("outdoor", paths=paths).depth_net
    assert net.train().kernels() == KBNetKernels(train, train, train)
    assert net.eval().kernels() == KBNetKernels(evaluation, evaluation, evaluation)


def test_kbnet_kernel_options_override_the_path_in_both_phases():
    net = build_kbnet("indoor", fast_decoder=False, fast_fused=True).depth_net
    assert net.train().kernels() == KBNetKernels(backward=True, decoder=False, fused=True)
    assert net.eval().kernels() == KBNetKernels(backward=False, decoder=False, fused=True)


def _depth(model, batch, training):
    model.train(training)
    with torch.no_grad():
        return model.forward_depth(batch.image, batch.sparse_depth, batch.validity,
                                   batch.intrinsics)


@pytest.mark.parametrize("name", ["voiced", "fusionnet", "kbnet"])
def test_the_mode_picks_the_path(name):
    """Eval mode computes the exact path's depth bit for bit (a model forced onto the exact path
    in training mode computes the same); training mode the fast path's, equal to rounding only."""
    from tests.test_official_losses import make_batch

    builders = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}
    batch = make_batch("indoor", masked=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.manual_seed(0)
        default = builders[name]("indoor")
        torch.manual_seed(0)
        exact = builders[name]("indoor", paths={"train": "exact"})
        reference = _depth(exact, batch, training=True)
        evaluated = _depth(default, batch, training=False)
        fast = _depth(default, batch, training=True)
    assert torch.equal(evaluated, reference)
    assert not torch.equal(fast, reference)
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-6 * float(reference.max()))


def test_a_bad_path_is_named():
    with pytest.raises(OptionsError, match=r"model 'voiced': invalid model\.options:\n"
                                           r"  model\.options\.paths\.train: .*'fast' or 'exact'"):
        build_voiced("indoor", paths={"train": "quick"})
    with pytest.raises(OptionsError, match=r"model\.options\.paths\.phase: Extra inputs"):
        build_kbnet("indoor", paths={"phase": "fast"})


# ------------------------------------------------------------------------------------------------
# identity
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["kbnet", "voiced", "fusionnet"])
def test_the_paths_enter_the_config_hash(name):
    default = _config(name)
    assert default.hash() != HASHES_BEFORE_PATHS[(name, None)]
    assert default.hash() != _config(name, paths={"train": "exact"}).hash()
    assert default.hash() != _config(name, paths={"eval": "fast"}).hash()
    # the same resolved paths, written out or not, are one identity
    assert default.hash() == _config(name, paths={"train": "fast", "eval": "exact"}).hash()
    assert default.hash() == _config(name, paths={"train": "fast"}).hash()
    assert untrained_key(default) != untrained_key(_config(name, paths={"train": "exact"}))
    assert default.identity()["model"]["options"] == {
        "paths": {"train": "fast", "eval": "exact",
                  "fast_kernels": settings.FAST_KERNELS_REVISION}}
    assert default.model.options == {}  # the stored configuration is as written


def test_the_fast_kernels_revision_enters_the_hash_and_a_dump_of_another_is_refused(monkeypatch):
    before = _config("voiced").hash()
    monkeypatch.setattr(settings, "FAST_KERNELS_REVISION", 99)
    assert _config("voiced").hash() != before
    # a dumped Paths (its revision included) validates back; another revision's is refused
    assert settings.Paths.model_validate({"train": "exact", "fast_kernels": 99}).train == "exact"
    with pytest.raises(OptionsError, match=r"paths: .*fast kernels revision 1; this version has "
                                           r"revision 99"):
        build_voiced("indoor", paths={"fast_kernels": 1})


def test_kbnet_quick_hash_changes_and_scaffold_unet_hashes_do_not():
    assert _config("kbnet", "quick").hash() != HASHES_BEFORE_PATHS[("kbnet", "quick")]
    for preset in (None, "quick"):
        config = _config("scaffold-unet", preset)
        assert config.hash() == HASHES_BEFORE_PATHS[("scaffold-unet", preset)]
        assert "paths" not in config.identity()["model"]["options"]


# ------------------------------------------------------------------------------------------------
# an imported official checkpoint evaluates on the exact path
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,setting", CASES)
def test_an_imported_checkpoint_evaluates_bit_exactly_on_the_exact_path(name, setting, tmp_path):
    depth_path, pose_path, depth, pose = write_official(tmp_path, name, setting)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        imported = import_official_checkpoint(name, [depth_path, pose_path], setting)
        fast_eval = import_official_checkpoint(name, [depth_path, pose_path], setting,
                                               paths={"eval": "fast"})
        direct = BUILDERS[name](setting, paths={"train": "exact"})  # run in training mode below
    assert not imported.training
    load_positionally(direct, depth, pose)
    image, sparse, validity, k = inputs(far=7.0 if setting == "indoor" else 60.0)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the untrained-ScaffNet warning: its prior was loaded
        evaluated = imported.forward_depth(image, sparse, validity, k)
        fast = fast_eval.forward_depth(image, sparse, validity, k)
        direct.train()
        if name == "fusionnet":
            direct.prior_net.eval()
        reference = direct.forward_depth(image, sparse, validity, k)
    assert torch.equal(evaluated, reference)
    assert not torch.equal(fast, reference)
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-6 * float(reference.max()))
