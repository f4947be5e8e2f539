r"""Hyper-parameter selection on the validation split, and rank stability across seeds.

Pure functions of the rows (:meth:`ResultStore.long_rows() <uncle_bench.results.store.ResultStore.long_rows>`
of split ``eval`` and of split ``val``) and the runs (:meth:`ResultStore.runs`); no database, no
torch. Only ``complete`` runs enter, and a seed counts once per candidate (the first run in
creation order), as in the paper tables.

**Selection** (:func:`select_hyperparameters`). A *group* is the complete runs of one model,
strategy and sequence, of one setup (harness and protocol version, preset, thread count, data:
:class:`~uncle_bench.reporting.paper_table.Setup`) and one configuration apart from
``strategy.params`` and the seed, whose candidates (the distinct ``strategy.params``) have the
same seeds. Each candidate :math:`c` is scored on the validation rows (the training samples
``eval.validation`` held out, never the evaluation split), per seed :math:`s`, by the
*criterion* on metric :math:`m` (default MAE), with :math:`v_j^k` the validation error on
dataset :math:`j` after stage :math:`k` and :math:`N` stages:

* ``final`` (default): :math:`V_s(c) = \frac{1}{N}\sum_{j=1}^{N} v_j^N`, the final model's mean
  validation error over every dataset of the sequence;
* ``average_performance``: :math:`V_s(c) = \frac{2}{N(N+1)}\sum_{k=1}^{N}\sum_{j\le k} v_j^k`,
  Average Performance on the validation split.

The selected candidate minimises :math:`\bar V(c) = \frac{1}{|S|}\sum_{s\in S} V_s(c)` over the
group's seeds :math:`S`; a tie goes to the candidate whose params come first (by key, then
numbers by value, other values by their JSON: ``lambda_ewc=1`` before ``lambda_ewc=100``). The selection reports the winner's *evaluation* numbers (AF, AP, SPTO of every
metric, mean ± sd over its seeds), which value won, and every candidate's :math:`\bar V` and
sample sd. A group in which a candidate lacks a validation score for a seed (runs made with
``eval.validation=0``) selects nothing and says so: the evaluation split is never the fallback.

**Across sequences** (:func:`select_across_sequences`). One value per strategy for every
sequence: over the selections of one model, strategy and setup apart from the data (preset,
thread count, harness and protocol versions) on several sequences, each candidate params present
in all of them scores its *relative validation error*
:math:`R(c) = \frac{1}{|Q|}\sum_{q\in Q} \bar V_q(c) / \min_{c'} \bar V_q(c')` over the
sequences :math:`Q` (1 = the best on every sequence), so a sequence's error scale (millimetres
outdoors against indoors) does not weigh in; the lowest :math:`R` wins (ties as above). Groups
that selected nothing stay out; a sequence with several selections (other seed sets or
configurations) makes the strategy choose nothing, and say so.

**Rank stability** (:func:`rank_stability`). For one model and sequence (and setup), the
*entries* are the strategies (each configuration a strategy was run with is an entry of its own,
e.g. ``ewc[lambda_ewc=100]``) and :math:`S` the seeds every entry has. Per seed
the entries are ranked by a CL metric of an error metric on the evaluation rows (lower is
better; tied scores share their mean rank). The ranking is *identical* when every seed gives the
same rank vector, and Kendall's :math:`\tau_b` between two seeds' scores :math:`x, y` is

.. math::
    \tau_b = \frac{\sum_{i<j} \operatorname{sgn}(x_i - x_j)\operatorname{sgn}(y_i - y_j)}
                  {\sqrt{(n_0 - n_x)(n_0 - n_y)}}, \quad n_0 = \tfrac{n(n-1)}{2},

with :math:`n_x, n_y` the pairs tied in :math:`x` resp. :math:`y` (1: the same order, -1: the
reverse; NaN when a seed ties every entry); the report gives its mean and minimum over the
:math:`|S|(|S|-1)/2` pairs of seeds.

**Ranks with uncertainty** (``RankStability.ranking``). Per measure, every entry with all its
seeds (not only the common ones) goes through
:func:`~uncle_bench.evaluation.ranking.rank_entries`: mean and 95 % bootstrap interval over its
seeds, and a rank interval from paired comparisons over common seeds (``"1"``, ``"1-2"``;
entries with fewer than 3 seeds are listed unranked, ``needs >= 3 seeds``). The paper tables
rank with the same function.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from uncle_bench.evaluation.aggregate import SeedAggregate, aggregate_seeds
from uncle_bench.evaluation.cl_metrics import CL_METRICS, average_performance
from uncle_bench.evaluation.ranking import EntryRank, rank_entries
from uncle_bench.evaluation.specs import LOWER_IS_BETTER, METRICS
from uncle_bench.reporting.paper_table import (
    Setup,
    _identity_part,
    _run_scores,
    _variant_labels,
    config_digest,
)
from uncle_bench.results.matrix import datasets_of, result_matrix

__all__ = [
    "CRITERIA",
    "Candidate",
    "Selection",
    "RankStability",
    "validation_score",
    "select_hyperparameters",
    "AcrossSelection",
    "select_across_sequences",
    "kendall_tau",
    "mean_ranks",
    "rank_stability",
    "selection_table",
    "ranks_table",
    "RANKS_COLUMNS",
    "format_selections",
]

#: the validation criteria of :func:`select_hyperparameters` (module docstring)
CRITERIA = ("final", "average_performance")
#: what :func:`rank_stability` ranks by unless told: (CL metric, error metric)
DEFAULT_MEASURES = (("average_forgetting_pct", "mae"), ("average_performance", "mae"))


def _canonical(params: Mapping[str, Any]) -> str:
    return json.dumps(dict(params), sort_keys=True, separators=(",", ":"), default=str)


def _params_order(params: Mapping[str, Any]) -> tuple:
    """A total order of params mappings: by key, then numbers by value, other values by their
    JSON (so ``lambda_ewc=1`` comes before ``lambda_ewc=100``)."""
    def value(v: Any) -> tuple:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return (0, float(v), "")
        return (1, 0.0, json.dumps(v, sort_keys=True, default=str))

    return tuple((k, value(params[k])) for k in sorted(params))


def _params_label(params: Mapping[str, Any]) -> str:
    if not params:
        return "{}"
    return ",".join(f"{k}={params[k]}" for k in sorted(params))


def validation_score(val_rows: Sequence[Mapping[str, Any]], datasets: Sequence[str], *,
                     metric: str = "mae", criterion: str = "final") -> float:
    """One run's validation score :math:`V_s` (module docstring) from its ``val`` rows; NaN
    when a cell it needs has no row."""
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    M = result_matrix(val_rows, metric, datasets)
    n = len(datasets)
    if n == 0:
        return math.nan
    if criterion == "final":
        last = M[n]
        return math.nan if np.isnan(last).any() else float(last.mean())
    try:
        return average_performance(M[1:])
    except ValueError:  # a cell v_j^k (j <= k) is missing
        return math.nan


@dataclass(frozen=True)
class Candidate:
    """One value of a strategy's params in a group: its runs (one per seed) and validation
    scores (``per_seed`` in the order of ``seeds``; ``validation`` their mean and sd)."""

    params: dict[str, Any]
    seeds: tuple[int, ...]
    run_ids: tuple[str, ...]
    per_seed: tuple[float, ...]
    validation: SeedAggregate

    @property
    def label(self) -> str:
        return _params_label(self.params)


@dataclass(frozen=True)
class Selection:
    """The selection of one group (module docstring): ``selected`` is ``None`` when no
    candidate can be selected, and ``note`` says why."""

    model: str
    strategy: str
    sequence: str
    setup: Setup
    seeds: tuple[int, ...]
    metric: str
    criterion: str
    candidates: tuple[Candidate, ...]
    selected: Candidate | None
    #: the selected candidate's evaluation numbers: ``"<cl metric>.<metric>"`` -> mean ± sd
    evaluation: dict[str, SeedAggregate] = field(default_factory=dict)
    note: str = ""


def _complete_runs(runs: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    out = [{**r, "run_id": r.get("run_id", r.get("id"))} for r in runs]
    return [r for r in out if r.get("status") == "complete"]


def _by_run(rows: Iterable[Mapping[str, Any]]) -> dict[str, list[Mapping[str, Any]]]:
    out: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        out.setdefault(row["run_id"], []).append(row)
    return out


def _params_of(run: Mapping[str, Any]) -> dict[str, Any]:
    return dict(((run.get("config") or {}).get("strategy") or {}).get("params") or {})


def _rest_digest(run: Mapping[str, Any]) -> str:
    """Digest of the run's configuration without seed, device, threads, data and strategy
    params: what the candidates of one group share."""
    config = _identity_part(run.get("config") or {})
    strategy = dict(config.get("strategy") or {})
    strategy.pop("params", None)
    config["strategy"] = strategy
    return _canonical(config)


def _datasets(run: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]) -> list[str]:
    return list(run.get("datasets") or datasets_of(rows))


def select_hyperparameters(rows: Iterable[Mapping[str, Any]],
                           val_rows: Iterable[Mapping[str, Any]],
                           runs: Iterable[Mapping[str, Any]], *, metric: str = "mae",
                           criterion: str = "final") -> list[Selection]:
    """Every group's selection (module docstring), in the order of the groups' first runs.

    :param rows: evaluation rows (split ``eval``) of the runs: what the winner reports.
    :param val_rows: validation rows (split ``val``): what selects.
    :param runs: the runs (``ResultStore.runs()`` rows); only ``complete`` ones enter.
    :param metric: the error metric of the criterion (default ``mae``).
    :param criterion: ``final`` or ``average_performance`` (:data:`CRITERIA`).
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {metric!r}")
    eval_by_run, val_by_run = _by_run(rows), _by_run(val_rows)
    # (sequence, setup, model, strategy, rest) -> params (canonical) -> seed -> run
    groups: dict[tuple, dict[str, dict[int, dict[str, Any]]]] = {}
    for run in _complete_runs(runs):
        key = (run["sequence"], Setup.of(run), run["model"], run["strategy"], _rest_digest(run))
        seeds = groups.setdefault(key, {}).setdefault(_canonical(_params_of(run)), {})
        seeds.setdefault(int(run["seed"]), run)
    out = []
    for (sequence, setup, model, strategy, _rest), by_params in groups.items():
        by_seeds: dict[tuple[int, ...], list[str]] = {}
        for canonical, seeds in by_params.items():
            by_seeds.setdefault(tuple(sorted(seeds)), []).append(canonical)
        for seeds, members in by_seeds.items():
            candidates = []
            for canonical in sorted(members, key=lambda c: _params_order(json.loads(c))):
                seed_runs = [by_params[canonical][s] for s in seeds]
                scores = []
                for run in seed_runs:
                    vrows = val_by_run.get(run["run_id"], [])
                    datasets = _datasets(run, eval_by_run.get(run["run_id"], []) or vrows)
                    scores.append(validation_score(vrows, datasets, metric=metric,
                                                   criterion=criterion) if vrows else math.nan)
                candidates.append(Candidate(json.loads(canonical), seeds,
                                            tuple(r["run_id"] for r in seed_runs), tuple(scores),
                                            aggregate_seeds(scores)))
            out.append(_select(model, strategy, sequence, setup, seeds, metric, criterion,
                               candidates, by_params, eval_by_run))
    return out


def _select(model, strategy, sequence, setup, seeds, metric, criterion, candidates, by_params,
            eval_by_run) -> Selection:
    def selection(selected=None, evaluation=None, note=""):
        return Selection(model, strategy, sequence, setup, seeds, metric, criterion,
                         tuple(candidates), selected, evaluation or {}, note)

    lacking = [c for c in candidates if any(math.isnan(v) for v in c.per_seed)]
    if len(lacking) == len(candidates):
        return selection(note="no validation rows: these runs were made without "
                              "eval.validation, so nothing is selected (the evaluation split "
                              "never selects)")
    if lacking:
        names = "; ".join(c.label for c in lacking)
        return selection(note=f"not selected: candidate(s) {names} lack a validation score "
                              "for some seed")
    winner = min(candidates, key=lambda c: (c.validation.mean, _params_order(c.params)))
    scores = []
    for run in (by_params[_canonical(winner.params)][s] for s in seeds):
        erows = eval_by_run.get(run["run_id"], [])
        scores.append(_run_scores(erows, _datasets(run, erows)))
    evaluation = {key: aggregate_seeds(s[key] for s in scores) for key in scores[0]}
    note = "one candidate" if len(candidates) == 1 else ""
    return selection(winner, evaluation, note)


@dataclass(frozen=True)
class AcrossSelection:
    """One value of a strategy's params for several sequences (module docstring):
    ``relative`` maps each candidate's label to :math:`R(c)`, ``selected`` the winner's params
    (``None`` with a ``note`` when no candidate is in every sequence's group)."""

    model: str
    strategy: str
    sequences: tuple[str, ...]
    preset: str | None
    criterion: str
    relative: dict[str, float]
    params: dict[str, dict[str, Any]]
    selected: dict[str, Any] | None
    note: str = ""

    @property
    def label(self) -> str:
        return "{}" if self.selected is None else _params_label(self.selected)


def select_across_sequences(selections: Iterable[Selection]) -> list[AcrossSelection]:
    """Per (model, strategy, setup apart from the data) with selections on two or more
    sequences: the params with the lowest mean relative validation error (module docstring)."""
    groups: dict[tuple, list[Selection]] = {}
    for sel in selections:
        if sel.selected is None:
            continue
        setup = sel.setup
        key = (sel.model, sel.strategy, setup.harness_version, setup.protocol_version,
               setup.preset, setup.num_threads, sel.metric, sel.criterion)
        groups.setdefault(key, []).append(sel)
    out = []
    for (model, strategy, _h, _p, preset, _t, metric, criterion), sels in groups.items():
        sequences = tuple(sorted({s.sequence for s in sels}))
        if len(sequences) < 2:
            continue
        crit = f"val_{criterion}_{metric} / best, mean over sequences"
        twice = sorted(q for q, n in Counter(s.sequence for s in sels).items() if n > 1)
        if twice:  # several seed sets (or configurations) on one sequence: no one score each
            out.append(AcrossSelection(model, strategy, sequences, preset, crit, {}, {}, None,
                                       f"several selections on {', '.join(twice)} (other seed "
                                       "sets or configurations): none chosen for all"))
            continue
        per_seq: dict[str, dict[str, float]] = {}
        params: dict[str, dict[str, Any]] = {}
        for sel in sels:
            best = min(c.validation.mean for c in sel.candidates)
            for c in sel.candidates:
                per_seq.setdefault(_canonical(c.params), {})[sel.sequence] = c.validation.mean / best
                params[_canonical(c.params)] = c.params
        shared = {k: v for k, v in per_seq.items() if len(v) == len(sequences)}
        relative = {_params_label(params[k]): float(np.mean(list(v.values())))
                    for k, v in sorted(shared.items(),
                                       key=lambda kv: _params_order(params[kv[0]]))}
        if not shared:
            out.append(AcrossSelection(model, strategy, sequences, preset, crit, {}, {}, None,
                                       "no candidate was run on every sequence"))
            continue
        winner = min(shared, key=lambda k: (float(np.mean(list(shared[k].values()))),
                                            _params_order(params[k])))
        out.append(AcrossSelection(model, strategy, sequences, preset, crit, relative,
                                   {_params_label(params[k]): params[k] for k in shared},
                                   params[winner]))
    return out


# --------------------------------------------------------------------------------------------
# Rank stability
# --------------------------------------------------------------------------------------------


def kendall_tau(x: Sequence[float], y: Sequence[float]) -> float:
    r"""Kendall's :math:`\tau_b` of two score vectors (formula: module docstring); NaN when
    either ties every pair or has fewer than two entries."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"kendall_tau needs two vectors of one length, got {a.shape}, {b.shape}")
    i, j = np.triu_indices(a.size, k=1)
    dx, dy = np.sign(a[i] - a[j]), np.sign(b[i] - b[j])
    untied_x, untied_y = np.count_nonzero(dx), np.count_nonzero(dy)
    if untied_x == 0 or untied_y == 0:
        return math.nan
    return float((dx * dy).sum() / math.sqrt(untied_x * untied_y))


def mean_ranks(scores: Sequence[float]) -> tuple[float, ...]:
    """Rank 1 for the lowest score; tied scores share the mean of their ranks."""
    values = [float(v) for v in scores]
    out = []
    for v in values:
        below = sum(1 for w in values if w < v)
        equal = sum(1 for w in values if w == v)
        out.append(below + (equal + 1) / 2)
    return tuple(out)


@dataclass(frozen=True)
class RankStability:
    """How stable the ranking of ``entries`` (strategies) by ``cl_metric`` of ``metric`` is
    across ``seeds`` (module docstring)."""

    model: str
    sequence: str
    setup: Setup
    cl_metric: str
    metric: str
    entries: tuple[str, ...]
    seeds: tuple[int, ...]
    #: seed -> the entries' scores, in the order of ``entries``
    scores: dict[int, tuple[float, ...]]
    #: seed -> the entries' ranks (1 = best; ties share their mean rank)
    ranks: dict[int, tuple[float, ...]]
    identical: bool | None
    tau_mean: float
    tau_min: float
    note: str = ""
    #: every entry's mean, 95 % interval and rank interval over all its seeds, in the order of
    #: ``entries`` (:func:`~uncle_bench.evaluation.ranking.rank_entries`)
    ranking: tuple[EntryRank, ...] = ()

    def order(self, seed: int) -> tuple[str, ...]:
        """The entries best first for ``seed`` (ties by name)."""
        return tuple(e for _r, e in sorted(zip(self.ranks[seed], self.entries)))


def rank_stability(rows: Iterable[Mapping[str, Any]], runs: Iterable[Mapping[str, Any]], *,
                   measures: Sequence[tuple[str, str]] = DEFAULT_MEASURES) -> list[RankStability]:
    """Per (model, sequence, setup) and measure ``(cl metric, metric)``: the seeds' rankings of
    the strategies on the evaluation ``rows``, whether they are identical, and Kendall's
    :math:`\\tau_b` between seeds (mean and minimum over the pairs); and the strategies' ranks
    with uncertainty over all their seeds (``ranking``). A (model, sequence) with fewer than two
    entries or two seeds common to all entries is reported with a ``note`` and NaN tau."""
    for cl, metric in measures:
        if cl not in CL_METRICS or metric not in METRICS:
            raise ValueError(f"unknown measure ({cl!r}, {metric!r}): expected a CL metric of "
                             f"{', '.join(CL_METRICS)} and a metric of {', '.join(METRICS)}")
    by_run = _by_run(rows)
    # (sequence, setup, model) -> (strategy, digest) -> seed -> run
    groups: dict[tuple, dict[tuple[str, str | None], dict[int, dict[str, Any]]]] = {}
    configs: dict[tuple, dict[str | None, Any]] = {}
    for run in _complete_runs(runs):
        key = (run["sequence"], Setup.of(run), run["model"])
        digest = config_digest(run.get("config"))
        groups.setdefault(key, {}).setdefault((run["strategy"], digest), {}) \
            .setdefault(int(run["seed"]), run)
        configs.setdefault(key + (run["strategy"],), {}).setdefault(digest, run.get("config"))
    cache: dict[str, dict[str, float]] = {}

    def score(run: Mapping[str, Any], key: str) -> float:
        if run["run_id"] not in cache:
            rrows = by_run.get(run["run_id"], [])
            cache[run["run_id"]] = _run_scores(rrows, _datasets(run, rrows))
        return cache[run["run_id"]][key]

    out = []
    for (sequence, setup, model), entries in groups.items():
        labels = {}
        for strategy, digest in entries:
            variant = _variant_labels(configs[(sequence, setup, model, strategy)])[digest] \
                .replace("strategy.params.", "")
            labels[(strategy, digest)] = f"{strategy}[{variant}]" if variant else strategy
        names = sorted(entries, key=lambda e: labels[e])
        common = sorted(set.intersection(*(set(entries[e]) for e in names)))
        for cl, metric in measures:
            note = ""
            if len(names) < 2:
                note = "one strategy: nothing to rank"
            elif len(common) < 2:
                note = f"{len(common)} seed(s) common to every strategy: stability needs two"
            scores = {s: tuple(score(entries[e][s], f"{cl}.{metric}") for e in names)
                      for s in common}
            if not note and any(math.isnan(v) for vals in scores.values() for v in vals):
                note = "a run lacks a cell of its matrix: not ranked"
            ranks = {s: mean_ranks(v) for s, v in scores.items()}
            if note:
                identical, taus = None, []
            else:
                identical = len({ranks[s] for s in common}) == 1
                taus = [kendall_tau(scores[a], scores[b])
                        for a, b in itertools.combinations(common, 2)]
            finite = [t for t in taus if not math.isnan(t)]
            ranking = rank_entries(
                {labels[e]: {s: score(run, f"{cl}.{metric}") for s, run in entries[e].items()}
                 for e in names}, lower_is_better=LOWER_IS_BETTER[metric])
            out.append(RankStability(
                model, sequence, setup, cl, metric, tuple(labels[e] for e in names),
                tuple(common), scores, ranks, identical,
                float(np.mean(finite)) if finite else math.nan,
                float(np.min(finite)) if finite else math.nan, note, tuple(ranking)))
    return out


# --------------------------------------------------------------------------------------------
# Tables (uncle-bench report --table selection | ranks) and the sweep's summary
# --------------------------------------------------------------------------------------------

_SHORT = {"average_forgetting_pct": "af", "average_performance": "ap", "spto": "spto"}


def selection_table(selections: Iterable[Selection]) -> pd.DataFrame:
    """One row per candidate: its group, params, validation mean and sd, ``selected``; the
    selected row also carries the evaluation numbers ``eval_<af|ap|spto>_<metric>`` (mean over
    seeds) and ``..._sd``; ``note`` says why a group selected nothing. Then, where a strategy
    was selected on two or more sequences, a row per candidate of
    :func:`select_across_sequences` (``sequence`` the sequences joined by ``" + "``,
    ``val_mean`` its relative validation error, ``selected`` the one value for all)."""
    selections = list(selections)
    records = []
    eval_keys = [f"{cl}.{m}" for m in METRICS for cl in CL_METRICS]
    for sel in selections:
        for cand in sel.candidates:
            chosen = sel.selected is not None and cand.params == sel.selected.params
            record = {
                "model": sel.model, "strategy": sel.strategy, "sequence": sel.sequence,
                "preset": sel.setup.preset, "seeds": ",".join(map(str, sel.seeds)),
                "params": cand.label, "criterion": f"val_{sel.criterion}_{sel.metric}",
                "val_mean": cand.validation.mean, "val_sd": cand.validation.sd,
                "selected": chosen, "note": sel.note,
            }
            for key in eval_keys:
                cl, metric = key.split(".")
                agg = sel.evaluation.get(key) if chosen else None
                record[f"eval_{_SHORT[cl]}_{metric}"] = agg.mean if agg else math.nan
                record[f"eval_{_SHORT[cl]}_{metric}_sd"] = agg.sd if agg else math.nan
            records.append(record)
    columns = list(records[0]) if records else None
    for across in select_across_sequences(selections):
        for label, value in (across.relative.items() or [("{}", math.nan)]):
            records.append({
                "model": across.model, "strategy": across.strategy,
                "sequence": " + ".join(across.sequences), "preset": across.preset, "seeds": "",
                "params": label, "criterion": across.criterion, "val_mean": value,
                "val_sd": math.nan, "selected": across.selected is not None
                and across.params.get(label) == across.selected, "note": across.note,
            })
    return pd.DataFrame.from_records(records, columns=columns)


RANKS_COLUMNS = [
    "model", "sequence", "preset", "ranked_by", "strategy", "n", "mean", "low", "high", "rank",
    "rank_note", "strategies", "seeds", "identical", "kendall_tau_mean", "kendall_tau_min",
    "rankings", "note",
]


def _rank_order(rank: EntryRank) -> tuple:
    """Ranked entries by rank interval, then name; the unranked after them, by name."""
    if rank.ranked:
        return (0, rank.rank_lo, rank.rank_hi, str(rank.name))
    return (1, 0, 0, str(rank.name))


def ranks_table(results: Iterable[RankStability]) -> pd.DataFrame:
    """One row per (model, sequence, measure, strategy), by rank: the strategy's seed count
    ``n``, ``mean`` and 95 % interval ``low``..``high`` over its seeds, ``rank`` (``1``,
    ``1-2``; empty when unranked, ``rank_note`` says why); then the measure's stability across
    the seeds common to every strategy (:data:`RANKS_COLUMNS`): the strategies, seeds, whether
    the per-seed ranking is identical, Kendall's tau (mean and min over seed pairs), each seed's
    order (``s0: a < b < c``, best first) and ``note``."""
    records = []
    for r in results:
        stability = {
            "strategies": len(r.entries), "seeds": ",".join(map(str, r.seeds)),
            "identical": r.identical, "kendall_tau_mean": r.tau_mean,
            "kendall_tau_min": r.tau_min,
            "rankings": "; ".join(f"s{s}: " + " < ".join(r.order(s)) for s in r.seeds),
            "note": r.note,
        }
        for rank in sorted(r.ranking, key=_rank_order):
            records.append({
                "model": r.model, "sequence": r.sequence, "preset": r.setup.preset,
                "ranked_by": f"{_SHORT[r.cl_metric]}_{r.metric}", "strategy": rank.name,
                "n": rank.n, "mean": rank.mean, "low": rank.low, "high": rank.high,
                "rank": rank.rank_text, "rank_note": rank.reason, **stability,
            })
    return pd.DataFrame.from_records(records, columns=RANKS_COLUMNS)


def format_selections(selections: Iterable[Selection]) -> list[str]:
    """Human-readable lines, one block per group (what ``uncle-bench sweep`` prints)."""
    lines = []
    for sel in selections:
        head = (f"{sel.model}/{sel.strategy}/{sel.sequence} seeds "
                f"{','.join(map(str, sel.seeds))}: ")
        cands = ", ".join(f"{c.label} {c.validation.format('.1f')}" for c in sel.candidates)
        crit = f"val_{sel.criterion}_{sel.metric}"
        if sel.selected is None:
            lines.append(head + f"{sel.note} ({crit}: {cands})")
            continue
        what = (f"one setting, params {sel.selected.label}" if len(sel.candidates) == 1
                else f"selected {sel.selected.label}")
        ap = sel.evaluation.get(f"average_performance.{sel.metric}")
        af = sel.evaluation.get(f"average_forgetting_pct.{sel.metric}")
        lines.append(head + f"{what} ({crit}: {cands}); evaluation "
                     f"AP {sel.metric} {ap.format('.1f') if ap else 'nan'}, AF {sel.metric} "
                     f"{af.format('.2f') if af else 'nan'} %")
    for across in select_across_sequences(selections):
        head = f"{across.model}/{across.strategy}/{' + '.join(across.sequences)}: "
        if across.selected is None:
            lines.append(head + across.note)
            continue
        cands = ", ".join(f"{k} {v:.3f}" for k, v in across.relative.items())
        lines.append(head + f"one value for all: {across.label} ({across.criterion}: {cands})")
    return lines
