"""The shared-stage cache: training keys, and reused stages equal recomputed ones."""

from __future__ import annotations

import warnings

import pytest
import torch

from uncle_bench.api import CLStrategy, StrategyParams
from uncle_bench.api.testing import contract_registry, tiny_config
from uncle_bench.core.checkpoint import load_stage_checkpoint
from uncle_bench.engine.cache import StageCache, run_training_keys
from uncle_bench.engine.runner import RunHooks, run_sequence
from uncle_bench.results.store import ResultStore
from uncle_bench_plugins.strategies.ancl import ANCL
from uncle_bench_plugins.strategies.cmp import CMP
from uncle_bench_plugins.strategies.ewc import EWC
from uncle_bench_plugins.strategies.finetune import Finetune
from uncle_bench_plugins.strategies.lwf import LwF
from uncle_bench_plugins.strategies.replay import Replay

BUILTINS = {"finetune": Finetune, "ewc": EWC, "lwf": LwF, "replay": Replay, "cmp": CMP,
            "ancl": ANCL}


class _NoParams(StrategyParams):
    """none"""


class ThirdParty(CLStrategy):
    """A third-party strategy that declares nothing: every stage is its own."""

    name = "thirdparty"
    Params = _NoParams


def _registry():
    return contract_registry(
        strategies={**BUILTINS, "thirdparty": ThirdParty},
        sequences={"tiny-ab": ["tiny-a", "tiny-b"], "tiny-ba": ["tiny-b", "tiny-a"]},
    )


class _UseCache(RunHooks):
    """Gives the run ``cache`` and records its training keys."""

    def __init__(self, cache):
        self.cache, self.keys, self.run = cache, [], None

    def after_setup(self, run):
        run.cache = self.cache if self.cache is not None else False
        self.keys = run_training_keys(run)
        self.run = run


def _run(tmp_path, label, strategy, cache=None, registry=None, **kw):
    where = tmp_path / label
    hooks = _UseCache(cache)
    result = run_sequence(tiny_config(strategy, **kw), db_url=str(where / "r.sqlite"),
                          workdir=where / "work", registry=registry or _registry(), hooks=hooks)
    store = ResultStore(str(where / "r.sqlite"))
    try:
        rows = [{k: v for k, v in r.items() if k not in ("run_id", "strategy")}
                for r in store.long_rows()]
        losses = [{k: v for k, v in r.items() if k != "run_id"} for r in store.loss_history()]
        stages = store.stages(result.run_id)
    finally:
        store.close()
    checkpoints = [load_stage_checkpoint(where / "work" / s["checkpoint"])
                   for s in stages if s["stage"] >= 1]
    return result, hooks.keys, rows, losses, checkpoints


def test_declarations_of_the_builtins_and_the_safe_default():
    assert Finetune().changes_training(1) is False and Finetune().changes_training(5) is False
    for cls in (EWC, LwF, Replay, CMP, ANCL):
        strategy = cls()
        assert strategy.changes_training(1) is False, cls.name
        assert strategy.changes_training(2) and strategy.changes_training(3), cls.name
    assert ThirdParty.first_changed_stage == 1 and ThirdParty().changes_training(1)


def test_training_keys_share_stage_one_and_prefixes(tmp_path):
    reg = _registry()
    keys = {}
    for name in ("finetune", "ewc", "replay", "thirdparty"):
        keys[name] = _run(tmp_path, name, name, registry=reg, steps=2)[1]
    # stage 1: one key for every built-in; the undeclared third-party strategy has its own
    assert keys["finetune"][0] == keys["ewc"][0] == keys["replay"][0]
    assert keys["thirdparty"][0] != keys["finetune"][0]
    # from stage 2 on, a strategy that changes the stage has its own chain
    assert len({keys[n][1] for n in keys}) == 4
    assert len({keys[n][2] for n in keys}) == 4
    # a sequence that starts with the same datasets shares its stages; another order does not
    ab = _run(tmp_path, "ab", "ewc", registry=reg, steps=2, sequence="tiny-ab")[1]
    ba = _run(tmp_path, "ba", "ewc", registry=reg, steps=2, sequence="tiny-ba")[1]
    assert ab == keys["ewc"][:2]
    assert ba[0] != ab[0] and ba[1] != ab[1]
    # the seed, the settings and the hyper-parameters of a strategy where it acts enter the key
    other_seed = _run(tmp_path, "seed", "ewc", registry=reg, steps=2, seed=1)[1]
    assert other_seed[0] != keys["ewc"][0]
    lam = _run(tmp_path, "lam", "ewc", registry=reg, steps=2, params={"lambda_ewc": 10.0})[1]
    assert lam[0] == keys["ewc"][0] and lam[1] != keys["ewc"][1]
    longer = _run(tmp_path, "longer", "ewc", registry=reg, steps=3)[1]
    assert longer[0] != keys["ewc"][0]


def test_thread_count_and_torch_build_enter_the_key(tmp_path):
    from uncle_bench.engine.identity import environment_identity

    config = tiny_config()
    one = environment_identity(config, device="cpu", code=["uncle_bench"], num_threads=1)
    two = environment_identity(config, device="cpu", code=["uncle_bench"], num_threads=2)
    assert one["num_threads"] == 1 and two["num_threads"] == 2
    assert one["torch"]["torch"] == torch.__version__
    assert one["code"]["uncle_bench"] == two["code"]["uncle_bench"]


@pytest.mark.parametrize("strategy", ["ewc", "replay", "cmp"])
def test_a_reused_stage_gives_the_rows_of_a_recomputed_one(tmp_path, strategy):
    cache = StageCache(tmp_path / "cache")
    _run(tmp_path, "producer", "finetune", cache=cache)
    assert (cache.hits, cache.stored) == (0, 3)
    reused = _run(tmp_path, "reused", strategy, cache=cache)
    assert (cache.hits, cache.stored) == (1, 5)  # stage 1 from finetune; stages 2-3 its own
    fresh = _run(tmp_path, "fresh", strategy, cache=None)
    assert reused[2] == fresh[2]  # every a_j^k, exactly
    assert reused[3] == fresh[3]  # the loss history of every stage
    # the stage checkpoints (model, optimizer, strategy state: Fisher / buffers, RNG) agree too
    for a, b in zip(reused[4], fresh[4]):
        for name in ("model", "optimizer", "strategy", "rng", "stream"):
            assert _same(getattr(a, name), getattr(b, name)), (strategy, a.stage, name)


def test_a_fully_cached_run_trains_nothing_and_a_damaged_entry_is_recomputed(tmp_path):
    cache = StageCache(tmp_path / "cache")
    first = _run(tmp_path, "first", "finetune", cache=cache)
    again = _run(tmp_path, "again", "finetune", cache=cache)
    assert cache.hits == 3 and again[2] == first[2]
    cache.path(first[1][1]).write_bytes(b"not a checkpoint")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        third = _run(tmp_path, "third", "finetune", cache=cache)
    assert any("unreadable" in str(w.message) for w in caught)
    assert third[2] == first[2] and cache.hits == 5 and cache.stored == 4


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(
            _same(x, y) for x, y in zip(a, b))
    return a == b


def test_plain_runs_use_the_cache_only_when_the_environment_says_so(tmp_path, monkeypatch):
    from uncle_bench.engine.cache import CACHE_ENV, cache_from_env

    monkeypatch.delenv(CACHE_ENV, raising=False)
    assert cache_from_env(tmp_path) is None
    for off in ("0", "off", ""):
        monkeypatch.setenv(CACHE_ENV, off)
        assert cache_from_env(tmp_path) is None
    monkeypatch.setenv(CACHE_ENV, "1")
    assert cache_from_env(tmp_path).root == tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "elsewhere"))
    assert cache_from_env(tmp_path).root == tmp_path / "elsewhere"
