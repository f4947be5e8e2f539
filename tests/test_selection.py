"""Validation split held out of the training data, hyper-parameter selection on it, and rank
stability across seeds."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest
import sqlalchemy as sa
import yaml
from typer.testing import CliRunner

from uncle_bench.api.testing import contract_registry, tiny_config
from uncle_bench.api.testing.tiny import TinyA, TinyB, TinyC
from uncle_bench.cli.app import app
from uncle_bench.engine.config import RunConfig
from uncle_bench.engine.identity import stage_key, training_key
from uncle_bench.engine.runner import run_sequence
from uncle_bench.engine.validation import HeldOut, held_out_indices, validation_count
from uncle_bench.evaluation.cl_metrics import average_performance
from uncle_bench.reporting.paper_table import build_tables
from uncle_bench.reporting.selection import (
    RANKS_COLUMNS,
    kendall_tau,
    mean_ranks,
    rank_stability,
    ranks_table,
    select_across_sequences,
    select_hyperparameters,
    selection_table,
)
from uncle_bench.results.bundle import bundle_runs
from uncle_bench.results.matrix import result_matrices
from uncle_bench.results.store import SCHEMA_REVISION, ResultRow, ResultStore

# --------------------------------------------------------------------------------------------
# Tiny datasets whose training samples have ground truth (the contract datasets' true depth)
# --------------------------------------------------------------------------------------------


class _GT:
    def train_ground_truth(self, index):
        return self._frames("train", int(index))["depth"]


class GTA(_GT, TinyA):
    name = "gt-a"


class GTB(_GT, TinyB):
    name = "gt-b"


class GTC(_GT, TinyC):
    name = "gt-c"


def _strategies(extra=None):
    from uncle_bench_plugins.strategies.ewc import EWC
    from uncle_bench_plugins.strategies.finetune import Finetune
    from uncle_bench_plugins.strategies.replay import Replay

    return {"finetune": Finetune, "ewc": EWC, "replay": Replay, **(extra or {})}


def gt_registry(**extra):
    """Also what the sweep's workers load (``registry: test_selection:gt_registry``)."""
    return contract_registry(strategies=_strategies(extra),
                             datasets={c.name: c for c in (GTA, GTB, GTC)},
                             sequences={"gt-ab": ["gt-a", "gt-b"], "gt-3": ["gt-a", "gt-b", "gt-c"]})


def _config(validation=None, **kw):
    cfg = tiny_config(steps=kw.pop("steps", 3), dataset_options={"num_train": 8, "num_eval": 2},
                      **kw)
    if validation is None:
        return cfg
    return RunConfig.model_validate({**cfg.model_dump(mode="json"),
                                     "eval": {**cfg.model_dump(mode="json")["eval"],
                                              "validation": validation}})


# --------------------------------------------------------------------------------------------
# The held-out split
# --------------------------------------------------------------------------------------------


def test_the_split_is_by_index_and_the_same_for_every_run():
    assert [validation_count(v, 10) for v in (0, 0.25, 0.01, 3, 3.0)] == [0, 2, 1, 3, 3]
    held = held_out_indices("gt-a", 8, 3)
    assert held == sorted(held) and len(set(held)) == 3 and all(0 <= i < 8 for i in held)
    assert held_out_indices("gt-a", 8, 3) == held  # no seed: every run holds out these
    assert set(held_out_indices("gt-a", 8, 2)) <= set(held)  # a prefix of one permutation
    view = HeldOut(GTA(options={"num_train": 8}), 3)
    view.prepare()
    assert view.num_train() == 5 and view.held_out == held
    assert [view.train_sample(i).key for i in range(5)] == [f"train/{i}" for i in view.kept]
    assert view.fingerprint() == GTA(options={"num_train": 8}).fingerprint()
    with pytest.raises(IndexError, match="3 held out"):
        view.train_sample(5)


class Recorder:
    """A Replay that records the keys of every batch a step trains on and of every sample it
    reads of ``ctx.dataset`` and ``ctx.previous``."""

    seen: list[str] = []


def _recording_replay():
    from uncle_bench_plugins.strategies.replay import Replay

    class RecordingReplay(Replay):
        name = "recording"

        def transform_batches(self, batches, ctx):
            out = super().transform_batches(batches, ctx)
            for batch in out:
                Recorder.seen.extend(f"{batch.dataset}:{k}" for k in batch.keys)
            return out

    return RecordingReplay


def test_held_out_samples_never_reach_training_and_are_scored_apart(tmp_path):
    Recorder.seen = []
    registry = gt_registry(recording=_recording_replay())
    cfg = _config(validation=3, strategy="recording", sequence="gt-3", steps=4,
                  params={"buffer_size": 8})
    db = tmp_path / "r.sqlite"
    result = run_sequence(cfg, db_url=str(db), workdir=tmp_path / "w", registry=registry)
    held = {f"{name}:train/{i}" for name in ("gt-a", "gt-b", "gt-c")
            for i in held_out_indices(name, 8, 3)}
    assert len(held) == 9 and Recorder.seen
    assert not held & set(Recorder.seen)
    # replay batches of earlier datasets were trained on too (and none of them was held out)
    assert {k.split(":")[0] for k in Recorder.seen} == {"gt-a", "gt-b", "gt-c"}
    store = ResultStore(str(db))
    try:
        rows, val = store.long_rows(), store.long_rows(split="val")
        bundle = bundle_runs(store, [result.run_id])[0]
    finally:
        store.close()
    assert len(rows) == len(val) == 4 * 3 * 4  # stages 0-3 x datasets x metrics
    assert {r["value"] for r in rows}.isdisjoint({r["value"] for r in val})
    # the matrices, tables and bundles are the evaluation rows'
    for metric, matrix in result_matrices(rows, result.datasets).items():
        np.testing.assert_array_equal(result.matrices[metric], matrix)
    assert len(bundle["rows"]) == 48 and {r["num_images"] for r in bundle["rows"]} == {2}
    out = CliRunner().invoke(app, ["report", "--db", str(db), "--format", "csv"])
    assert out.exit_code == 0, out.output
    assert len(list(csv.DictReader(io.StringIO(out.stdout)))) == 48
    engine = sa.create_engine(f"sqlite:///{db}")
    with engine.connect() as conn:
        counts = dict(conn.execute(sa.text(
            "SELECT split, count(*) FROM results GROUP BY split")).fetchall())
        images = conn.execute(sa.text(
            "SELECT DISTINCT num_images FROM results WHERE split = 'val'")).scalars().all()
    engine.dispose()
    assert counts == {"eval": 48, "val": 48} and images == [3]


def test_validation_zero_changes_no_number_and_on_it_changes_every_key(tmp_path):
    registry = gt_registry()
    plain, zero = _config(sequence="gt-ab"), _config(validation=0, sequence="gt-ab")
    assert "validation" not in plain.model_dump(mode="json")["eval"]
    assert plain.model_dump(mode="json") == zero.model_dump(mode="json")
    assert plain.hash() == zero.hash()
    on = _config(validation=2, sequence="gt-ab")
    assert on.hash() != plain.hash()
    assert _config(validation=2.0, sequence="gt-ab").hash() == on.hash()
    a = GTA(options={"num_train": 8})
    assert stage_key("", on, a, 1) != stage_key("", plain, a, 1)
    strategy = registry.strategy("finetune")()
    assert training_key("", on, "f", 1, strategy) != training_key("", plain, "f", 1, strategy)
    runs = {}
    for label, cfg in (("plain", plain), ("zero", zero)):
        db = tmp_path / f"{label}.sqlite"
        result = run_sequence(cfg, db_url=str(db), workdir=tmp_path / label, registry=registry)
        store = ResultStore(str(db))
        try:
            runs[label] = ([{k: v for k, v in r.items() if k != "run_id"}
                            for r in store.long_rows()], store.long_rows(split="val"),
                           result.stage_keys)
        finally:
            store.close()
    assert runs["plain"] == runs["zero"] and runs["plain"][1] == []


def test_a_dataset_without_training_ground_truth_or_with_too_few_samples_is_refused(tmp_path):
    registry = gt_registry()
    db = tmp_path / "r.sqlite"
    with pytest.raises(ValueError, match="dataset 'tiny-a' provides no ground truth"):
        run_sequence(_config(validation=2, sequence="tiny-3"), db_url=str(db),
                     workdir=tmp_path / "w", registry=registry)
    with pytest.raises(ValueError, match="holds out 8 of dataset 'gt-a'"):
        run_sequence(_config(validation=8, sequence="gt-ab"), db_url=str(db),
                     workdir=tmp_path / "w", registry=registry)
    if db.exists():
        store = ResultStore(str(db))
        try:
            assert store.runs() == []  # refused before any run row was written
        finally:
            store.close()


@pytest.mark.parametrize("value, expected", [
    ("-1", "greater than or equal to 0"),
    ("1.5", "a count (1, 2, ...) or a fraction in (0, 1)"),
    ("abc", "valid number"),
    ("inf", "finite number"),
    ("nan", "eval.validation"),
])
def test_a_bad_validation_value_is_named_in_the_error(value, expected):
    from uncle_bench.engine.config import ConfigError, build_config

    with pytest.raises(ConfigError) as info:
        build_config(preset="smoke", set_items=[f"eval.validation={value}"])
    assert "eval.validation" in str(info.value) and expected in str(info.value)


# --------------------------------------------------------------------------------------------
# Selection on constructed rows
# --------------------------------------------------------------------------------------------

DATASETS = ["d1", "d2"]


def _run(run_id, strategy, params, seed, *, sequence="q", status="complete", validation=2):
    config = {"model": {"name": "m"}, "strategy": {"name": strategy, "params": params},
              "sequence": sequence, "seed": seed,
              "eval": {"batch_size": 1, "untrained": True, "validation": validation}}
    return {"id": run_id, "model": "m", "strategy": strategy, "sequence": sequence, "seed": seed,
            "status": status, "datasets": DATASETS, "config": config, "preset": "smoke",
            "harness_version": "1", "protocol_version": "1", "num_threads": 1,
            "data_fingerprints": {"d1": "a", "d2": "b"}}


def _rows(run_id, matrix, metric="mae"):
    """Rows of one run: ``matrix[k-1][j-1] = a_j^k`` of ``metric`` (other metrics 1.0)."""
    out = []
    for k, row in enumerate(matrix, start=1):
        for j, value in enumerate(row, start=1):
            for m in ("mae", "rmse", "imae", "irmse"):
                out.append({"run_id": run_id, "stage": k, "eval_dataset": DATASETS[j - 1],
                            "eval_index": j, "metric": m,
                            "value": value if m == metric else 1.0})
    return out


def _grid_rows():
    """EWC at three lambdas x two seeds: 100 is best on validation, 10000 on evaluation."""
    runs, rows, val = [], [], []
    val_final = {1: 500.0, 100: 300.0, 10000: 400.0}  # mean of the last validation row
    eval_final = {1: 450.0, 100: 350.0, 10000: 250.0}
    for lam in (1, 100, 10000):
        for seed in (0, 1):
            rid = f"ewc-{lam}-{seed}"
            runs.append(_run(rid, "ewc", {"lambda_ewc": lam}, seed))
            shift = 10.0 * seed
            rows += _rows(rid, [[200.0, 900.0], [eval_final[lam] + shift, eval_final[lam] + shift]])
            val += _rows(rid, [[100.0, 800.0], [val_final[lam] + shift, val_final[lam] + shift]])
    return rows, val, runs


def test_selection_picks_the_best_validation_value_not_the_best_evaluation_one():
    rows, val, runs = _grid_rows()
    [sel] = select_hyperparameters(rows, val, runs)
    assert sel.selected is not None and sel.selected.params == {"lambda_ewc": 100}
    assert sel.seeds == (0, 1) and sel.note == ""
    means = {c.params["lambda_ewc"]: c.validation.mean for c in sel.candidates}
    assert means == {1: 505.0, 100: 305.0, 10000: 405.0}
    assert [c.per_seed for c in sel.candidates if c.params["lambda_ewc"] == 100] == [(300.0, 310.0)]
    # the winner's *evaluation* numbers: AP of [[200, .], [350 + 10 s, 350 + 10 s]] per seed s
    ap = sel.evaluation["average_performance.mae"]
    assert ap.mean == pytest.approx((900.0 / 3 + 920.0 / 3) / 2) and ap.n == 2
    af = sel.evaluation["average_forgetting_pct.mae"]
    assert af.mean == pytest.approx(((350 - 200) / 200 * 100 + (360 - 200) / 200 * 100) / 2)
    # the evaluation split alone would have picked 10000
    by_eval = min((1, 100, 10000), key=lambda lam: sum(
        r["value"] for r in rows if r["run_id"] == f"ewc-{lam}-0" and r["stage"] == 2
        and r["metric"] == "mae"))
    assert by_eval == 10000
    # the other criterion: validation Average Performance over the lower triangle
    [ap_sel] = select_hyperparameters(rows, val, runs, criterion="average_performance")
    assert ap_sel.selected.params == {"lambda_ewc": 100}
    ap_means = {c.params["lambda_ewc"]: c.validation.mean for c in ap_sel.candidates}
    assert ap_means[100] == pytest.approx((100 + 300 + 300 + 100 + 310 + 310) / 6)


def test_ties_break_by_params_and_missing_validation_is_said_not_replaced():
    rows, val, runs = _grid_rows()
    # lambda 1 and 100 tie on validation: the smaller value wins (1), not the JSON order
    val = [({**r, "value": 300.0 + 10.0 * int(r["run_id"][-1])}
            if r["stage"] == 2 and r["metric"] == "mae" and "-10000-" not in r["run_id"] else r)
           for r in val]
    [sel] = select_hyperparameters(rows, val, runs)
    assert sel.selected.params == {"lambda_ewc": 1}
    # no validation rows (runs made with eval.validation=0): nothing is selected, and it says so
    [none] = select_hyperparameters(rows, [], runs)
    assert none.selected is None and "no validation rows" in none.note and none.evaluation == {}
    # one candidate's validation rows missing for one seed: nothing is selected either
    partial = [r for r in val if r["run_id"] != "ewc-100-1"]
    [part] = select_hyperparameters(rows, partial, runs)
    assert part.selected is None and "lambda_ewc=100" in part.note
    # candidates of other seeds, other configurations or incomplete runs are other groups
    extra = [_run("ewc-5-7", "ewc", {"lambda_ewc": 5}, 7),
             _run("ewc-5-0", "ewc", {"lambda_ewc": 5}, 0, validation=3),
             _run("ewc-6-0", "ewc", {"lambda_ewc": 6}, 0, status="failed")]
    sels = select_hyperparameters(rows, val, runs + extra)
    assert sorted(s.seeds for s in sels) == [(0,), (0, 1), (7,)]
    assert [len(s.candidates) for s in sels] == [3, 1, 1]


def test_one_value_across_sequences_minimises_the_mean_relative_validation_error():
    """Indoors (errors ~300) lambda 100 wins by 10 %; outdoors (errors ~3000) lambda 1 wins by
    5 %: the relative errors (1.0 + 1.05) / 2 < (1.1 + 1.0) / 2 pick 100, where summing the raw
    errors would let the outdoor scale decide (1)."""
    runs, rows, val = [], [], []
    for sequence, scores in (("in", {1: 330.0, 100: 300.0}), ("out", {1: 3000.0, 100: 3150.0})):
        for lam, v in scores.items():
            rid = f"{sequence}-{lam}"
            run = _run(rid, "ewc", {"lambda_ewc": lam}, 0, sequence=sequence)
            run["data_fingerprints"] = {"d1": sequence, "d2": sequence}  # another data digest
            runs.append(run)
            rows += _rows(rid, [[200.0, 900.0], [250.0, 250.0]])
            val += _rows(rid, [[100.0, 800.0], [v, v]])
    # a strategy selected on one sequence only gets no across-sequence value
    runs.append(_run("lwf-in", "lwf", {"lambda_lwf": 0.1}, 0, sequence="in"))
    rows += _rows("lwf-in", [[200.0, 900.0], [250.0, 250.0]])
    val += _rows("lwf-in", [[100.0, 800.0], [300.0, 300.0]])
    sels = select_hyperparameters(rows, val, runs)
    assert {s.sequence: s.selected.params for s in sels if s.strategy == "ewc"} == {
        "in": {"lambda_ewc": 100}, "out": {"lambda_ewc": 1}}
    [across] = select_across_sequences(sels)
    assert (across.strategy, across.sequences, across.selected) == (
        "ewc", ("in", "out"), {"lambda_ewc": 100})
    assert across.relative == pytest.approx({"lambda_ewc=1": 1.05, "lambda_ewc=100": 1.025})
    table = selection_table(sels)
    both = table[table["sequence"] == "in + out"]
    assert list(both["params"]) == ["lambda_ewc=1", "lambda_ewc=100"]
    assert list(both["selected"]) == [False, True]
    assert both["val_mean"].tolist() == pytest.approx([1.05, 1.025])
    # a candidate missing on one sequence is not a candidate for all
    [partial] = select_across_sequences([s for s in sels if s.sequence == "in"] + [
        s for s in select_hyperparameters(rows, val, [r for r in runs if r["id"] != "out-100"])
        if s.sequence == "out"])
    assert partial.selected == {"lambda_ewc": 1} and list(partial.relative) == ["lambda_ewc=1"]
    # two seed sets on one sequence: no single score per sequence, nothing chosen, said so
    extra = _run("in-100-s1", "ewc", {"lambda_ewc": 100}, 1, sequence="in")
    extra["data_fingerprints"] = {"d1": "in", "d2": "in"}
    more = select_hyperparameters(rows + _rows("in-100-s1", [[200.0, 900.0], [250.0, 250.0]]),
                                  val + _rows("in-100-s1", [[100.0, 800.0], [300.0, 300.0]]),
                                  runs + [extra])
    [clash] = [a for a in select_across_sequences(more) if a.strategy == "ewc"]
    assert clash.selected is None and "several selections on in" in clash.note


# --------------------------------------------------------------------------------------------
# Rank stability on constructed rows
# --------------------------------------------------------------------------------------------


def _strategy_rows(scores):
    """``scores[seed][strategy] = a_2^2`` (a_1^1 = 100, a_1^2 = 100 + 10 x score)."""
    runs, rows = [], []
    for seed, by_strategy in scores.items():
        for strategy, s in by_strategy.items():
            rid = f"{strategy}-{seed}"
            runs.append(_run(rid, strategy, {}, seed))
            rows += _rows(rid, [[100.0, 0.0], [100.0 + 10.0 * s, s]])
    return rows, runs


def test_a_stable_ranking_has_tau_one_and_an_unstable_one_says_so():
    stable = {0: {"a": 1.0, "b": 2.0, "c": 3.0}, 1: {"a": 1.5, "b": 2.5, "c": 9.0},
              2: {"a": 0.5, "b": 4.0, "c": 5.0}}
    rows, runs = _strategy_rows(stable)
    results = {r.cl_metric: r for r in rank_stability(rows, runs)}
    assert set(results) == {"average_forgetting_pct", "average_performance"}
    for r in results.values():
        assert r.identical is True and r.tau_mean == 1.0 and r.tau_min == 1.0
        assert r.entries == ("a", "b", "c") and r.seeds == (0, 1, 2)
        assert r.order(1) == ("a", "b", "c")
    # seed 1 swaps b and c: tau(s0, s1) = tau(s1, s2) = (2 - 1) / 3, tau(s0, s2) = 1
    unstable = {**stable, 1: {"a": 1.5, "b": 9.0, "c": 2.5}}
    rows, runs = _strategy_rows(unstable)
    r = {x.cl_metric: x for x in rank_stability(rows, runs)}["average_performance"]
    assert r.identical is False and r.order(1) == ("a", "c", "b")
    assert r.tau_mean == pytest.approx((1 / 3 + 1 + 1 / 3) / 3) and r.tau_min == pytest.approx(1 / 3)
    # ranks with uncertainty: a is below b and c at every seed; b and c swap at seed 1
    ranking = {x.name: x for x in r.ranking}
    assert {n: x.rank_text for n, x in ranking.items()} == {"a": "1", "b": "2-3", "c": "2-3"}
    assert ranking["a"].n == 3 and ranking["a"].mean == pytest.approx(
        np.mean([average_performance([[100.0, 0.0], [100.0 + 10.0 * s, s]]) for s in (1.0, 1.5, 0.5)]))
    table = ranks_table([r])
    assert list(table.columns) == RANKS_COLUMNS
    assert list(table["strategy"]) == ["a", "b", "c"] and list(table["rank"]) == ["1", "2-3", "2-3"]
    assert list(table["kendall_tau_min"]) == pytest.approx([1 / 3] * 3)
    # one seed only: reported, not ranked
    rows, runs = _strategy_rows({0: stable[0]})
    one = rank_stability(rows, runs)[0]
    assert one.identical is None and math.isnan(one.tau_mean) and "two" in one.note
    assert {(x.n, x.rank_text, x.reason) for x in one.ranking} == {(1, "", "needs >= 3 seeds")}


def test_kendall_tau_b_matches_scipy_with_ties():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.integers(0, 4, 7).astype(float), rng.integers(0, 4, 7).astype(float)
        expected = scipy_stats.kendalltau(x, y).statistic
        got = kendall_tau(x, y)
        assert (math.isnan(got) and math.isnan(expected)) or got == pytest.approx(expected)
    assert kendall_tau([1, 2, 3], [3, 2, 1]) == -1.0 and math.isnan(kendall_tau([1, 1], [1, 2]))
    assert mean_ranks([3.0, 1.0, 3.0]) == (2.5, 1.0, 2.5)


# --------------------------------------------------------------------------------------------
# The old schema, the sweep and the report tables
# --------------------------------------------------------------------------------------------


def test_a_database_of_revision_0003_opens_and_its_rows_read_as_eval(tmp_path):
    from alembic import command
    from alembic.config import Config

    from uncle_bench.results.store import MIGRATIONS_DIR

    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    engine = sa.create_engine(url)
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    with engine.begin() as conn:
        config.attributes["connection"] = conn
        command.upgrade(config, "0003")
        conn.execute(sa.text(
            "INSERT INTO runs (id, created_at, status, model, strategy, sequence, datasets, seed, "
            "config, config_hash, harness_version, torch_version, device, plugins) VALUES "
            "('old', '2026-12-01 00:00:00', 'complete', 'm', 'ewc', 'q', '[\"d1\"]', 0, '{}', "
            "'h', '1', 't', 'cpu', '[]')"))
        conn.execute(sa.text(
            "INSERT INTO results (run_id, stage, train_dataset, eval_dataset, eval_index, metric, "
            "value, unit, num_images) VALUES ('old', 1, 'd1', 'd1', 1, 'mae', 123.5, 'mm', 4)"))
        assert "split" not in {c["name"] for c in sa.inspect(conn).get_columns("results")}
    engine.dispose()
    store = ResultStore(url)
    try:
        assert store.schema_revision() == SCHEMA_REVISION == "0004"
        assert [(r["stage"], r["value"]) for r in store.long_rows()] == [(1, 123.5)]
        assert store.long_rows(split="val") == []
        # the same cell of the validation split is a row of its own
        store.write_stage("old", 2, "d1", [ResultRow("d1", 1, "mae", 7.0, "mm", 2, split="val"),
                                           ResultRow("d1", 1, "mae", 8.0, "mm", 4)],
                          stage_key="k", steps=1, wall_time_s=0.1)
        assert [r["value"] for r in store.long_rows(split="val")] == [7.0]
        assert [r["value"] for r in store.long_rows()] == [123.5, 8.0]
    finally:
        store.close()
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        splits = conn.execute(sa.text("SELECT stage, split FROM results ORDER BY id")).fetchall()
    engine.dispose()
    assert [tuple(s) for s in splits] == [(1, "eval"), (2, "val"), (2, "eval")]


def test_a_sweep_with_a_hyper_parameter_axis_reports_the_selection(tmp_path):
    grid = {
        "registry": "test_selection:gt_registry", "models": ["tiny"],
        "strategies": ["finetune", {"name": "ewc", "grid": {"lambda_ewc": [1.0, 10000.0]}}],
        "sequences": ["gt-ab"], "seeds": [0, 1], "num_threads": 1, "workers": 1, "retries": 0,
        "config": {
            "train": {"unit": "steps", "schedule": [{"lr": 1.0e-3, "until": 2}], "batch_size": 4,
                      "crop": "dataset", "log_every": 2, "pose": "dataset"},
            "loss": {"w_smoothness": 0.1}, "device": "cpu",
            "data": {"common_options": {"num_train": 6, "num_eval": 2}},
            "eval": {"validation": 2},
        },
    }
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(grid))
    db = tmp_path / "r.sqlite"
    runner = CliRunner()
    out = runner.invoke(app, ["sweep", str(path), "--db", str(db), "--workdir",
                              str(tmp_path / "w"), "--quiet"])
    assert out.exit_code == 0, out.output
    assert "hyper-parameter selection on the validation split" in out.output
    line = next(x for x in out.output.splitlines() if "tiny/ewc/gt-ab seeds 0,1: selected" in x)
    assert "lambda_ewc=1.0" in line and "lambda_ewc=10000.0" in line
    sel = runner.invoke(app, ["report", "--db", str(db), "--table", "selection"])
    assert sel.exit_code == 0, sel.output
    table = list(csv.DictReader(io.StringIO(sel.stdout)))
    assert len(table) == 3  # finetune (one candidate) and ewc at two lambdas
    ewc = [r for r in table if r["strategy"] == "ewc"]
    assert sum(r["selected"] == "True" for r in ewc) == 1
    chosen = next(r for r in ewc if r["selected"] == "True")
    other = next(r for r in ewc if r["selected"] != "True")
    assert float(chosen["val_mean"]) <= float(other["val_mean"])
    assert chosen["eval_ap_mae"] and not other["eval_ap_mae"]
    # the winner's evaluation AP equals the paper table's cell of that configuration
    store = ResultStore(str(db))
    try:
        tables = build_tables(store.long_rows(), store.runs())
    finally:
        store.close()
    cells = [r.cell("average_performance.mae").mean for r in tables[0].rows
             if r.strategy == "ewc" and r.variant.endswith("=" + chosen["params"].split("=")[1])]
    assert cells == [pytest.approx(float(chosen["eval_ap_mae"]))]
    # an EWC cell (stage 1 reused from finetune's cache) has the rows of a plain run, both splits
    from uncle_bench.engine.sweep import load_grid, plan_sweep

    cell = next(c for c in plan_sweep(load_grid(path)).cells
                if c.config.strategy.name == "ewc" and c.config.seed == 1)
    plain_db = tmp_path / "plain.sqlite"
    run_sequence(cell.config, db_url=str(plain_db), workdir=tmp_path / "plain",
                 registry=gt_registry())
    for split in ("eval", "val"):
        got = []
        for where, run_id in ((db, cell.run_id), (plain_db, None)):
            store = ResultStore(str(where))
            try:
                got.append([{k: v for k, v in r.items() if k != "run_id"}
                            for r in store.long_rows(run_id, split=split)])
            finally:
                store.close()
        assert got[0] == got[1] and len(got[0]) == 3 * 2 * 4
    ranks = runner.invoke(app, ["report", "--db", str(db), "--table", "ranks"])
    assert ranks.exit_code == 0, ranks.output
    records = list(csv.DictReader(io.StringIO(ranks.stdout)))
    # one row per (measure, strategy entry); two seeds: listed, not ranked
    assert [r["ranked_by"] for r in records] == ["af_mae"] * 3 + ["ap_mae"] * 3
    assert {(r["n"], r["rank"], r["rank_note"]) for r in records} == {("2", "", "needs >= 3 seeds")}
    ap = records[3]
    assert ap["strategies"] == "3" and ap["seeds"] == "0,1" and ap["identical"] in ("True", "False")
    assert -1.0 <= float(ap["kendall_tau_mean"]) <= 1.0
