"""Ranks with uncertainty (:mod:`uncle_bench.evaluation.ranking`) on constructed seeds, and the
views it feeds: ``report --table ranks`` and the paper tables of ``report --format md``."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from uncle_bench.evaluation.ranking import (
    RESAMPLE_SEED,
    RESAMPLES,
    EntryRank,
    best_entries,
    bootstrap_interval,
    paired_interval,
    rank_entries,
)


def _by_name(ranks):
    return {r.name: r for r in ranks}


def _numpy_interval(values, n_resamples=RESAMPLES, seed=RESAMPLE_SEED):
    """The documented formula, written out with numpy alone."""
    x = np.asarray(values, dtype=float)
    idx = np.random.default_rng(seed).integers(0, len(x), size=(n_resamples, len(x)))
    means = x[idx].mean(axis=1)
    return tuple(np.percentile(means, [2.5, 97.5]))


# -- intervals -------------------------------------------------------------------------------


def _same(got, expected):
    """Equal up to floating-point rounding (the module sums the resamples in another order)."""
    return got == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_the_interval_is_the_documented_percentile_bootstrap():
    values = [29.09, 35.52, 27.40, 31.0]
    assert _same(bootstrap_interval(values), _numpy_interval(values))
    # the entry's interval uses its seeds in ascending order, whatever the mapping's order
    (r,) = rank_entries({"finetune": {2: 27.40, 0: 29.09, 3: 31.0, 1: 35.52}})
    assert _same((r.low, r.high), _numpy_interval(values))
    assert r.mean == pytest.approx(np.mean(values)) and r.n == 4
    # another resampling seed gives other numbers (the seed is used)
    six = values + [24.3, 33.1]
    assert _same(bootstrap_interval(six, seed=1), _numpy_interval(six, seed=1))
    assert bootstrap_interval(six, seed=1) != bootstrap_interval(six)
    # many seeds (nearly every resample distinct), another level and B
    rng = np.random.default_rng(7)
    for n in (5, 12):
        x = list(rng.normal(30.0, 4.0, n))
        assert _same(bootstrap_interval(x), _numpy_interval(x))
    x = list(rng.normal(0.0, 1.0, 9))
    idx = np.random.default_rng(RESAMPLE_SEED).integers(0, 9, size=(999, 9))
    expected = tuple(np.percentile(np.asarray(x)[idx].mean(axis=1), [5.0, 95.0]))
    assert _same(bootstrap_interval(x, level=0.9, resamples=999), expected)


def test_hand_checkable_intervals():
    # identical values: a point
    assert bootstrap_interval([4.5, 4.5, 4.5, 4.5]) == (4.5, 4.5)
    # two seeds {0, 1}: resample means 0, 0.5, 1 with probability 1/4, 1/2, 1/4 -> [0, 1]
    assert bootstrap_interval([0.0, 1.0]) == (0.0, 1.0)
    # three seeds: each constant resample has probability 1/27 > 2.5 % -> [min, max]
    assert bootstrap_interval([1.0, 5.0, 2.0]) == (1.0, 5.0)
    # one seed: no interval
    (one,) = rank_entries({"a": {0: 3.0}})
    assert one.mean == 3.0 and math.isnan(one.low) and math.isnan(one.high)


def test_same_input_same_output_and_independent_of_the_other_entries():
    entries = {"a": {0: 1.0, 1: 2.0, 2: 2.5, 3: 0.5}, "b": {0: 3.0, 1: 2.2, 2: 4.0, 3: 1.0},
               "c": {0: 9.0}}
    first, second = rank_entries(entries), rank_entries(dict(entries))
    assert first == second
    alone = rank_entries({"a": entries["a"]})[0]
    assert (alone.low, alone.high) == (first[0].low, first[0].high)


# -- ranks and bold ----------------------------------------------------------------------------


def test_a_clear_winner_is_ranked_one_alone_and_bolded():
    ranks = rank_entries({"ewc": {0: 19.2, 1: 20.1, 2: 18.7},
                          "finetune": {0: 29.1, 1: 35.5, 2: 27.4},
                          "lwf": {0: 31.0, 1: 34.0, 2: 30.0}})
    got = {r.name: (r.rank_lo, r.rank_hi, r.rank_text) for r in ranks}
    # finetune and lwf: lwf is worse at seeds 0 and 2 but better at seed 1, so they tie
    assert got == {"ewc": (1, 1, "1"), "finetune": (2, 3, "2-3"), "lwf": (2, 3, "2-3")}
    assert best_entries(ranks) == ["ewc"]


def test_a_tie_shares_the_rank_and_nothing_is_bolded_alone():
    # a is better at seeds 0 and 1, b at seed 2: the paired interval contains 0
    ranks = rank_entries({"a": {0: 1.0, 1: 2.0, 2: 3.0}, "b": {0: 2.0, 1: 3.0, 2: 1.0}})
    assert [r.rank_text for r in ranks] == ["1-2", "1-2"]
    assert best_entries(ranks) == []
    low, high = paired_interval({0: 1.0, 1: 2.0, 2: 3.0}, {0: 2.0, 1: 3.0, 2: 1.0})
    assert low < 0 < high and (low, high) == (-1.0, 2.0)  # three seeds: [min d, max d]


def test_fewer_than_three_seeds_is_listed_unranked_with_the_reason():
    ranks = _by_name(rank_entries({"a": {0: 1.0, 1: 1.1, 2: 0.9}, "b": {0: 5.0, 1: 6.0},
                                   "c": {0: math.nan, 1: 2.0, 2: math.nan}, "d": {}}))
    assert list(ranks) == ["a", "b", "c", "d"]  # the input's order, every entry listed
    for name in "bcd":
        assert ranks[name].ranked is False and ranks[name].rank_lo is None
        assert ranks[name].rank_text == ""
    assert ranks["b"].reason == ranks["c"].reason == "needs >= 3 seeds"
    assert ranks["c"].n == 1 and ranks["d"].reason == "no value" and math.isnan(ranks["d"].mean)
    # a alone is ranked: rank 1 of 1, but one ranked entry is no winner to bold
    assert ranks["a"].ranked and ranks["a"].rank_text == "1" and ranks["a"].reason == ""
    assert best_entries(ranks.values()) == []
    assert (ranks["b"].low, ranks["b"].high) == (5.0, 6.0)  # two seeds still get an interval


def test_paired_seeds_tell_apart_what_marginal_intervals_cannot():
    # the seeds move both methods together; a is 1 below b at every seed
    a = {0: 10.0, 1: 20.0, 2: 30.0, 3: 40.0}
    b = {s: v + 1.0 for s, v in a.items()}
    ra, rb = rank_entries({"a": a, "b": b})
    assert ra.high > rb.low  # the marginal intervals overlap (by far)
    assert paired_interval(a, b) == (-1.0, -1.0)
    assert (ra.rank_text, rb.rank_text) == ("1", "2") and best_entries([ra, rb]) == ["a"]
    # only common seeds pair: b without seeds 0, 1 has two seeds in common with a -> a tie
    b_short = {0: 11.0, 1: 21.0, 5: 99.0}
    assert paired_interval(a, b_short) is None
    assert [r.rank_text for r in rank_entries({"a": a, "b": b_short})] == ["1-2", "1-2"]


def test_higher_is_better_reverses_the_comparisons_not_the_numbers():
    entries = {"a": {0: 1.0, 1: 2.0, 2: 3.0}, "b": {0: 5.0, 1: 6.0, 2: 7.0}}
    low = _by_name(rank_entries(entries))
    high = _by_name(rank_entries(entries, lower_is_better=False))
    assert (low["a"].rank_text, low["b"].rank_text) == ("1", "2")
    assert (high["a"].rank_text, high["b"].rank_text) == ("2", "1")
    assert (high["a"].low, high["a"].high, high["a"].mean) == (1.0, 3.0, 2.0)
    assert paired_interval(entries["a"], entries["b"], lower_is_better=False) == (4.0, 4.0)


def test_rank_intervals_of_a_chain():
    # a < b < c at every seed, d equals c at seed 0 and ties with c
    ranks = rank_entries({"a": {0: 1.0, 1: 1.0, 2: 1.0}, "b": {0: 2.0, 1: 2.0, 2: 2.5},
                          "c": {0: 3.0, 1: 3.5, 2: 3.0}, "d": {0: 3.0, 1: 3.0, 2: 4.0}})
    assert [r.rank_text for r in ranks] == ["1", "2", "3-4", "3-4"]
    assert all(isinstance(r, EntryRank) for r in ranks)


@pytest.mark.parametrize("entries, message", [
    ({"ewc": {0: "12"}}, "entry 'ewc': seed 0 has score '12', expected a number"),
    ({"ewc": {0: True}}, "entry 'ewc': seed 0 has score True, expected a number"),
    ({"ewc": [1.0, 2.0]}, "entry 'ewc': expected a mapping seed -> score, got list"),
    ({"ewc": {0: 1.0, "s1": 2.0}}, "entry 'ewc': seed 's1' is not an integer"),
    ([("ewc", {0: 1.0})], "entries: expected a mapping name -> {seed: score}, got list"),
])
def test_bad_scores_are_named(entries, message):
    with pytest.raises(ValueError) as err:
        rank_entries(entries)
    assert str(err.value) == message


@pytest.mark.parametrize("kwargs, message", [
    ({"level": 1.0}, "interval level must be in (0, 1), got 1.0"),
    ({"resamples": 0}, "resamples must be a positive integer, got 0"),
    ({"min_seeds": 1}, "min_seeds must be an integer >= 2, got 1"),
])
def test_bad_settings_are_named(kwargs, message):
    with pytest.raises(ValueError) as err:
        rank_entries({"a": {0: 1.0}}, **kwargs)
    assert str(err.value) == message


def test_the_ranking_module_does_not_load_torch():
    code = "import sys, uncle_bench.evaluation.ranking; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


# -- the views: report --table ranks, the paper tables, the seed table ------------------------


@pytest.fixture
def ranked_db(tmp_path):
    from test_paper_tables import _ranked_database

    return _ranked_database(tmp_path / "ranked.sqlite")


def _report(db, *args):
    from typer.testing import CliRunner

    from uncle_bench.cli import app

    result = CliRunner().invoke(app, ["report", "--db", db, *args])
    assert result.exit_code == 0, result.output
    return result.stdout


def test_report_ranks_lists_each_strategy_with_interval_and_rank(ranked_db):
    import csv
    import io

    records = list(csv.DictReader(io.StringIO(_report(ranked_db, "--table", "ranks"))))
    voiced = {(r["ranked_by"], r["strategy"]): r for r in records if r["model"] == "voiced"}
    # AF MAE: ewc's forgetting is below finetune's at every seed -> 1 and 2
    assert [(k[1], voiced[k]["rank"]) for k in voiced if k[0] == "af_mae"] == [
        ("ewc", "1"), ("finetune", "2")]
    # AP MAE: finetune is lower at seeds 0 and 2, ewc at seed 1 -> a shared rank (by name)
    assert [(k[1], voiced[k]["rank"]) for k in voiced if k[0] == "ap_mae"] == [
        ("ewc", "1-2"), ("finetune", "1-2")]
    finetune = voiced[("ap_mae", "finetune")]
    assert finetune["n"] == "3" and float(finetune["mean"]) == pytest.approx(110.0)
    assert (float(finetune["low"]), float(finetune["high"])) == (105.0, 115.0)  # [min, max]
    assert finetune["kendall_tau_mean"] and finetune["seeds"] == "0,1,2"  # stability kept
    # the same numbers as the function on the per-seed values
    expected = _by_name(rank_entries({"ewc": {0: 114.0, 1: 114.5, 2: 115.0},
                                      "finetune": {0: 105.0, 1: 115.0, 2: 110.0}}))
    assert [voiced[("ap_mae", n)]["rank"] for n in expected] == [
        r.rank_text for r in expected.values()]
    md = _report(ranked_db, "--table", "ranks", "--format", "markdown")
    assert "| rank | rank_note |" in md.splitlines()[0]


def test_report_md_bolds_only_a_significant_best(ranked_db):
    text = _report(ranked_db, "--format", "md")
    header = next(ln for ln in text.splitlines() if ln.startswith("| Model"))
    assert "| n | Rank (AP MAE) | AF MAE (%) |" in header
    rows = {tuple(c.strip() for c in ln.strip("|").split("|")[:2]): [
        c.strip() for c in ln.strip("|").split("|")]
        for ln in text.splitlines() if ln.startswith(("| voiced", "| kbnet"))}
    ewc, finetune = rows[("voiced", "ewc")], rows[("voiced", "finetune")]
    assert ewc[2:5] == ["3", "1-2", "**-9.17 [-10.00, -8.33]**"]  # AF MAE: rank 1 alone, bold
    assert finetune[4] == "20.00 [10.00, 30.00]"
    # AP MAE: finetune has the lowest mean (110 < 114.5) but ties with ewc: bold for neither
    assert finetune[8] == "110.00 [105.00, 115.00]" and ewc[8] == "114.50 [114.00, 115.00]"
    assert rows[("kbnet", "finetune")][3] == "3"


def test_the_seed_table_has_the_bootstrap_interval(ranked_db):
    from test_paper_tables import _read

    from uncle_bench.reporting.tables import seed_table

    table = seed_table(*_read(ranked_db))
    row = table[(table["strategy"] == "finetune") & (table["model"] == "voiced")
                & (table["metric"] == "mae")].iloc[0]
    # AF 10, 30, 20 % over seeds 0, 1, 2: three seeds -> [min, max]
    assert (row["average_forgetting_pct_low"], row["average_forgetting_pct_high"]) == \
        pytest.approx((10.0, 30.0))
    assert row["average_performance"] == pytest.approx(110.0) and row["seeds"] == 3
    # SPTO per seed: S = (2 later + 100) / 3 (final-model errors), P = 100 (the diagonal)
    spto = [2 * s * 100 / (s + 100) for s in ((2 * later + 100) / 3 for later in (110, 130, 120))]
    assert (row["spto_low"], row["spto_high"]) == pytest.approx(_numpy_interval(spto))
    one = seed_table(*_read(ranked_db))  # deterministic: the same table again
    assert one.equals(table)
