"""uncle_bench.api.testing: the tiny datasets and model, make_context, run_tiny and the contract
suites, exercised on two strategies written as third-party plugins (tests/contract_plugins), on
deliberately broken ones, and on every built-in strategy of the live registry."""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

import pytest
import torch
from contract_plugins import ewc_like, replay_like
from pydantic import Field

from uncle_bench.api import (
    CLStrategy,
    DatasetAdapter,
    PluginSource,
    StrategyParams,
    get_registry,
    load_registry,
    named_depth_parameters,
)
from uncle_bench.api.testing import (
    TINY_DATASETS,
    TINY_SEQUENCE,
    TinyA,
    TinyB,
    TinyModel,
    check_dataset,
    check_model,
    check_strategy,
    contract_registry,
    make_context,
)
from uncle_bench.ops.geometry import warp

CONTRACT_PLUGINS = Path(__file__).parent / "contract_plugins"
BUILTIN_STRATEGIES = get_registry().names("strategies")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread in this module: the tiny runs use one (``num_threads=1``) and restore the
    count after, and on a loaded 2-core machine regrowing the thread pool between them costs
    seconds while tiny tensors gain nothing from a second thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

# --------------------------------------------------------------------------------------------
# The third-party-style plugins
# --------------------------------------------------------------------------------------------


def test_contract_plugins_register_through_their_hook():
    extra = [(module, PluginSource(f"{module.__name__}-dist", "0.1", module.__name__))
             for module in (replay_like, ewc_like)]
    registry = load_registry(strict=True, extra_plugins=extra)
    assert registry.strategy("replay-like") is replay_like.ReplayLike
    assert registry.strategy("ewc-like") is ewc_like.EWCLike


def test_contract_plugins_import_nothing_from_uncle_bench_but_the_api():
    files = sorted(CONTRACT_PLUGINS.glob("*.py"))
    assert {f.name for f in files} >= {"replay_like.py", "ewc_like.py"}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path.name}:{node.lineno}: relative import"
                modules = [node.module or ""]
            else:
                continue
            for module in modules:
                if module.split(".")[0].startswith("uncle_bench"):
                    where = f"{path.name}:{node.lineno}"
                    assert module == "uncle_bench.api", f"{where} imports {module}"


@pytest.mark.parametrize("strategy", [replay_like.ReplayLike, ewc_like.EWCLike],
                         ids=lambda cls: cls.name)
def test_contract_plugins_pass_check_strategy(tmp_path, strategy):
    check_strategy(strategy, tmp_path)


# --------------------------------------------------------------------------------------------
# Broken strategies fail the check they break
# --------------------------------------------------------------------------------------------


class UndescribedParams(StrategyParams):
    weight: float = Field(1.0, description="described")
    hidden: int = 3


class Undescribed(CLStrategy):
    """A field of Params has no description: check (a)."""

    name = "undescribed"
    Params = UndescribedParams


class CountingParams(StrategyParams):
    weight: float = Field(0.05, ge=0, description="weight of the stage-count penalty")


class ForgetsItsCount(CLStrategy):
    """Penalises the weights by the number of finished stages, but its state_dict() leaves that
    number out: a resumed run trains stage 3 without the penalty: check (e)."""

    name = "forgets-its-count"
    Params = CountingParams

    def __init__(self, params=None):
        super().__init__(params)
        self.finished = 0

    def loss_terms(self, batches, depths, ctx):
        squares = sum(p.pow(2).sum() for p in named_depth_parameters(ctx.model).values())
        return {"count": self.params.weight * self.finished * squares}

    def after_stage(self, ctx):
        self.finished += 1

    def load_state_dict(self, state):
        pass  # accepts anything, restores nothing


class SharedCounter(ForgetsItsCount):
    """Counts in a class attribute shared by every instance (state that outlives a run), and so
    saves and restores it faithfully yet a second identical run differs: check (d)."""

    name = "shared-counter"
    _calls = itertools.count()

    def after_stage(self, ctx):
        self.finished = next(SharedCounter._calls)

    def state_dict(self):
        return {"finished": self.finished}

    def load_state_dict(self, state):
        self.finished = state["finished"]


class LoadsNothing(ewc_like.EWCLike):
    """load_state_dict() drops the Fisher: check (c)."""

    name = "loads-nothing"

    def load_state_dict(self, state):
        self.fisher = None


@pytest.mark.parametrize(
    ("strategy", "check", "detail"),
    [
        (Undescribed, "(a) params", "hidden"),
        (LoadsNothing, "(c) state round-trip", "state['fisher']"),
        (SharedCounter, "(d) determinism", "differs"),
        (ForgetsItsCount, "(e) resume", "differs from the uninterrupted run"),
    ],
    ids=["a-params", "c-state", "d-determinism", "e-resume"],
)
def test_a_broken_strategy_fails_the_check_it_breaks(tmp_path, strategy, check, detail):
    with pytest.raises(AssertionError) as info:
        check_strategy(strategy, tmp_path)
    message = str(info.value)
    assert f"failed check {check}" in message and detail in message, message
    assert strategy.__name__ in message


def test_check_strategy_reports_a_crash_in_a_hook_as_the_failed_check(tmp_path):
    class Crashes(CLStrategy):
        name = "crashes"

        def after_stage(self, ctx):
            if ctx.stage == 2:
                raise RuntimeError("boom in after_stage")

    with pytest.raises(AssertionError, match=r"failed check \(b\) run: .*RuntimeError: boom"):
        check_strategy(Crashes, tmp_path)


# --------------------------------------------------------------------------------------------
# Every built-in strategy honours the contract (through the registry, by name)
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILTIN_STRATEGIES)
def test_builtin_strategies_pass_check_strategy(tmp_path, name):
    check_strategy(get_registry().strategy(name), tmp_path, model="tiny")


# --------------------------------------------------------------------------------------------
# Tiny model, tiny datasets, contract registry, make_context
# --------------------------------------------------------------------------------------------


def test_check_model_on_the_tiny_model(tmp_path):
    check_model(TinyModel, tmp_path)


def test_check_model_fails_a_factory_that_ignores_the_setting(tmp_path):
    with pytest.raises(AssertionError, match=r"failed check build \(outdoor\)"):
        check_model(lambda setting, **options: TinyModel("indoor"), tmp_path)


@pytest.mark.parametrize("cls", TINY_DATASETS, ids=lambda cls: cls.name)
def test_check_dataset_on_the_tiny_datasets(cls):
    check_dataset(cls)
    check_dataset(cls, options={"num_train": 3, "num_eval": 1, "height": 16, "width": 24})


def test_check_dataset_fails_images_in_0_255():
    class Bytes(TinyA):
        name = "bytes"

        def train_sample(self, index):
            sample = super().train_sample(index)
            sample.image = sample.image * 255
            return sample

    with pytest.raises(AssertionError, match=r"failed check samples: train_sample\(0\) image"):
        check_dataset(Bytes)
    with pytest.raises(AssertionError, match=r"(?s)failed check options: .*num_trian"):
        check_dataset(TinyA, options={"num_trian": 3})


def _photometric_error(sample, depth):
    """Mean |I_t - warp(I_tau, depth, K, g_tau_t)| over prev and next (2-pixel border left out)."""
    total = 0.0
    for source, pose in ((sample.prev, sample.pose_prev), (sample.next, sample.pose_next)):
        rec, _ = warp(source[None], depth[None], sample.intrinsics[None], pose[None])
        total += float((rec - sample.image[None]).abs()[..., 2:-2, 4:-4].mean())
    return total


def test_tiny_datasets_given_poses_are_exact_and_the_scenes_differ():
    depths = []
    for cls in TINY_DATASETS:
        adapter = cls()
        sample, depth = adapter.train_sample(3), adapter._frames("train", 3)["depth"]
        assert isinstance(adapter, DatasetAdapter) and sample.key == "train/3"
        fits = _photometric_error(sample, depth)
        wrong = min(_photometric_error(sample, depth * s) for s in (0.8, 1.25))
        assert fits < 0.5 * wrong, cls.name
        depths.append(float(depth.mean()))
    assert len({round(d, 1) for d in depths}) == 3  # three scene depths: a domain shift


def test_contract_registry_holds_the_tiny_plugins_and_the_authors_own():
    registry = contract_registry(strategies={"ewc-like": ewc_like.EWCLike})
    assert registry.sequence("tiny-3") == list(TINY_SEQUENCE) == ["tiny-a", "tiny-b", "tiny-c"]
    assert registry.model("tiny") is TinyModel
    assert registry.strategy("ewc-like") is ewc_like.EWCLike
    assert registry.names("strategies") == ["ewc-like"]


def test_make_context_applies_the_models_train_per_setting_entry_as_a_run_does():
    from uncle_bench.api.testing import tiny_config

    config = tiny_config()
    config = config.model_copy(update={"train": type(config.train)(**{
        **config.train.model_dump(),
        "per_setting": {"indoor": {"schedule": [{"lr": 5e-4, "until": 4}], "crop": "none"}},
    })})
    ctx = make_context(stage=1, config=config)  # the tiny model is indoor
    assert ctx.lr_at(0) == 5e-4 and ctx.train_crop(ctx.dataset) is None
    assert ctx.make_optimizer(ctx.model.parameters()).param_groups[0]["lr"] == 5e-4
    assert ctx.config.train.per_setting == {}
    outdoor = make_context(TinyModel("outdoor"), stage=1, config=config)
    assert outdoor.lr_at(0) == 1e-3 and outdoor.train_crop(outdoor.dataset) == (16, 24)


def test_make_context_is_a_runner_like_context_for_unit_testing_hooks():
    rng = torch.get_rng_state()
    ctx = make_context(stage=1, seed=3)
    assert torch.equal(torch.get_rng_state(), rng)  # the model was built on a private stream
    assert (ctx.stage, ctx.num_stages, ctx.dataset.name, ctx.previous) == (1, 3, "tiny-a", [])
    batch = ctx.make_batch(ctx.dataset, [0, 1, 2])
    total, terms, depth = ctx.loss_fn(ctx.model, batch)
    assert set(terms) == {"color", "structure", "sparse_depth", "smoothness"}
    assert torch.isfinite(total) and depth.shape == (3, 1, 24, 32)
    assert ctx.lr_at(0) == 1e-3 and ctx.train_crop(ctx.dataset) == (16, 24)
    assert ctx.make_optimizer(ctx.model.parameters()).param_groups[0]["lr"] == 1e-3
    assert list(ctx.progress(range(3), desc="x", total=3)) == [0, 1, 2]

    strategy = replay_like.ReplayLike({"buffer_size": 3, "per_dataset": 2})
    strategy.after_stage(ctx)
    assert [b["dataset"] for b in strategy.buffers] == ["tiny-a"]
    assert len(strategy.buffers[0]["indices"]) == 3
    later = make_context(ctx.model, stage=2, datasets=[ctx.dataset, TinyB()])
    strategy.before_stage(later)
    new = later.make_batch(later.dataset, [0, 1, 2, 3])
    out = strategy.transform_batches([new], later)
    assert [len(b) for b in out] == [4, 2] and out[1].image.shape[-2:] == (16, 24)
    assert out[1].dataset == "tiny-a"
