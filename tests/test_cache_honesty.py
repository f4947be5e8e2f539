"""The shared-stage cache is honest about strategies: a strategy whose step hooks act on a stage
trains that stage itself whatever it declares, check_strategy (check (f)) fails a declaration that
a cached stage contradicts, and the six built-ins still share stage 1."""

from __future__ import annotations

import copy

import pytest
import torch
from pydantic import Field

from uncle_bench.api import CLStrategy, StrategyParams, named_depth_parameters, to_cpu
from uncle_bench.api.testing import check_strategy, contract_registry, tiny_config
from uncle_bench.engine.cache import CACHE_ENV, StageCache, run_training_keys
from uncle_bench.engine.identity import first_observed_stage, step_hooks, strategy_in_key
from uncle_bench.engine.runner import RunHooks, run_sequence
from uncle_bench_plugins.strategies.ancl import ANCL
from uncle_bench_plugins.strategies.cmp import CMP
from uncle_bench_plugins.strategies.ewc import EWC
from uncle_bench_plugins.strategies.finetune import Finetune
from uncle_bench_plugins.strategies.lwf import LwF
from uncle_bench_plugins.strategies.replay import Replay

BUILTINS = {"finetune": Finetune, "ewc": EWC, "lwf": LwF, "replay": Replay, "cmp": CMP,
            "ancl": ANCL}


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread, as the tiny runs use (they restore the count after each run)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class SIParams(StrategyParams):
    c: float = Field(0.1, ge=0.0, description="weight of the importance-weighted penalty")


class SILike(CLStrategy):
    """Synaptic-Intelligence-like: ``after_step`` accumulates each depth parameter's squared
    gradient into ``importance`` in every stage, stage 1 included; from stage 2 the loss gets
    ``c * sum importance * (theta - theta*)^2``. It declares stage 1 unchanged, which its
    ``after_step`` contradicts (the importance of stage 1 comes from stage 1's steps)."""

    name = "si-like"
    Params = SIParams
    first_changed_stage = 2

    def __init__(self, params=None):
        super().__init__(params)
        self.importance: dict[str, torch.Tensor] | None = None
        self.anchor: dict[str, torch.Tensor] | None = None
        #: the stage of every after_step call (not state: what the tests count)
        self.observed: list[int] = []

    def loss_terms(self, batches, depths, ctx):
        if self.anchor is None:
            return {}
        params = named_depth_parameters(ctx.model)
        penalty = sum((self.importance[n] * (p - self.anchor[n]).pow(2)).sum()
                      for n, p in params.items())
        return {"si": self.params.c * penalty}

    def _start(self, params):
        if self.importance is None:  # zero importance before the first step, as SI's omega
            self.importance = {n: torch.zeros_like(p.detach()) for n, p in params.items()}

    def after_step(self, ctx):
        self.observed.append(ctx.stage)
        params = named_depth_parameters(ctx.model)
        self._start(params)
        for n, p in params.items():
            if p.grad is not None:
                self.importance[n] += p.grad.detach().pow(2)

    def after_stage(self, ctx):
        params = named_depth_parameters(ctx.model)
        self._start(params)
        self.anchor = {n: p.detach().clone() for n, p in params.items()}

    def state_dict(self):
        return {"importance": to_cpu(self.importance), "anchor": to_cpu(self.anchor)}

    def load_state_dict(self, state):
        self.importance = None if state["importance"] is None else dict(state["importance"])
        self.anchor = None if state["anchor"] is None else dict(state["anchor"])


class SILikeFlagged(SILike):
    """SILike that also claims its step hooks do nothing in stage 1 (false)."""

    name = "si-like-flagged"
    first_observed_stage = 2


class EWCWithSI(EWC):
    """A subclass of a built-in that adds an after_step accumulating in stage 1; it inherits
    EWC's first_changed_stage = 2 and first_observed_stage = 2."""

    name = "ewc-with-si"

    def __init__(self, params=None):
        super().__init__(params)
        self.steps_seen = 0

    def after_step(self, ctx):
        self.steps_seen += 1


def _registry():
    return contract_registry(strategies={**BUILTINS, "si-like": SILike,
                                         "si-like-flagged": SILikeFlagged,
                                         "ewc-with-si": EWCWithSI})


class _Record(RunHooks):
    """Gives the run ``cache`` (None: leave it to the environment) and records its training
    keys, its strategy and the strategy's state after each stage."""

    def __init__(self, cache=None):
        self.cache, self.keys, self.strategy, self.states = cache, [], None, {}

    def after_setup(self, run):
        if self.cache is not None:
            run.cache = self.cache
        self.strategy, self.keys = run.strategy, run_training_keys(run)

    def after_stage(self, run, stage, log):
        self.states[stage] = copy.deepcopy(run.strategy.state_dict())


def _run(tmp_path, label, strategy, cache=None, echo=None, steps=4):
    hooks = _Record(cache)
    where = tmp_path / label
    run_sequence(tiny_config(strategy, steps=steps), db_url=str(where / "r.sqlite"),
                 workdir=where / "work", registry=_registry(), hooks=hooks, echo=echo)
    return hooks


def test_a_strategy_that_accumulates_in_after_step_trains_stage_one_under_the_cache_env(
        tmp_path, monkeypatch):
    cache_dir = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(cache_dir))
    producer = _run(tmp_path, "finetune", "finetune")
    assert len(list(cache_dir.rglob("*.pt"))) == 3  # finetune's three stages
    lines: list[str] = []
    si = _run(tmp_path, "si", "si-like", echo=lines.append)
    # stage 1 was trained for it: after_step ran on each of its 4 steps, the importance is real
    assert si.strategy.observed.count(1) == 4
    importance = si.states[1]["importance"]
    assert importance is not None and all(bool((t > 0).any()) for t in importance.values())
    assert si.keys[0] != producer.keys[0]
    assert len(list(cache_dir.rglob("*.pt"))) == 6  # its own three stages, none reused
    assert any("strategy 'si-like' overrides loss_terms, after_step, which a stage taken from "
               "the shared-stage cache does not run: stage 1 is trained for it" in line
               for line in lines), lines


def test_the_builtins_share_stage_one_and_a_step_observing_strategy_does_not(tmp_path):
    cache = StageCache(tmp_path / "cache")
    keys = {name: _run(tmp_path, name, name, cache=cache, steps=2).keys
            for name in [*BUILTINS, "si-like"]}
    # stage 1 trained once (by finetune) for the six built-ins; si-like trains its own
    assert len({keys[name][0] for name in BUILTINS}) == 1
    assert keys["si-like"][0] != keys["finetune"][0]
    assert cache.hits == 5
    assert cache.stored == 3 + 5 * 2 + 3


def test_a_subclass_that_adds_a_step_hook_is_not_covered_by_its_bases_declaration(tmp_path):
    assert first_observed_stage(EWC()) == 2 and first_observed_stage(ANCL()) == 2
    assert first_observed_stage(CMP()) == 2  # Replay's hooks, Replay's declaration
    assert first_observed_stage(Finetune()) is None and step_hooks(Finetune()) == []
    assert step_hooks(EWCWithSI()) == ["before_stage", "loss_terms", "after_step"]
    assert first_observed_stage(EWCWithSI()) == 1
    assert strategy_in_key(EWCWithSI(), 1) and not strategy_in_key(EWC(), 1)
    # a class that declares first_observed_stage itself covers the hooks it inherits: the cache
    # trusts SILikeFlagged's false claim, and check (f) is what fails it (below)
    assert first_observed_stage(SILike()) == 1 and first_observed_stage(SILikeFlagged()) == 2
    assert not strategy_in_key(EWCWithSI(), 1, trust_declaration=True)
    # a hook set on the instance is covered by no declaration either
    patched = EWC()
    patched.after_step = lambda ctx: None
    assert "after_step" in step_hooks(patched) and first_observed_stage(patched) == 1
    # a run of the subclass trains its stage 1 and its after_step sees those steps
    cache = StageCache(tmp_path / "cache")
    ewc = _run(tmp_path, "ewc", "ewc", cache=cache, steps=2)
    sub = _run(tmp_path, "sub", "ewc-with-si", cache=cache, steps=2)
    assert sub.keys[0] != ewc.keys[0] and cache.hits == 0
    assert sub.strategy.steps_seen == 3 * 2


def test_a_wrong_first_observed_stage_is_refused_by_name():
    class BadFlag(SILike):
        name = "bad-flag"
        first_observed_stage = 0

    with pytest.raises(ValueError, match=r"^strategy 'bad-flag': first_observed_stage must be "
                       r"None or a stage number >= 1, got 0$"):
        first_observed_stage(BadFlag())


@pytest.mark.parametrize("strategy", [SILike, SILikeFlagged], ids=lambda c: c.name)
def test_check_strategy_fails_a_stage_one_declaration_its_after_step_contradicts(tmp_path,
                                                                                  strategy):
    with pytest.raises(AssertionError) as info:
        check_strategy(strategy, tmp_path)
    message = str(info.value)
    assert message.startswith(f"check_strategy({strategy.__name__!r}) failed check "
                              "(f) shared stages: "), message
    assert f"strategy {strategy.name!r} declares stage(s) 1 unchanged (first_changed_stage = 2)" \
        in message, message
    assert "that run differs from one that trains them itself after stage 1: " \
        "strategy['importance']['depth_net.image_encoder.0.weight']: tensor values differ" \
        in message, message
    assert "It overrides loss_terms, after_step" in message, message
