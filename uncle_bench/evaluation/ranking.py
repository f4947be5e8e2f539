r"""Ranks with uncertainty: mean and 95 % bootstrap interval over seeds, and rank groups from
paired comparisons over common seeds (pure numpy, no torch).

One function feeds every ranked view (``uncle-bench report --table ranks``, the paper tables of
``report --format latex|md|html``, the static site)::

    >>> from uncle_bench.evaluation.ranking import best_entries, rank_entries
    >>> ranks = rank_entries({"ewc": {0: 19.2, 1: 20.1, 2: 18.7},
    ...                       "finetune": {0: 29.1, 1: 35.5, 2: 27.4},
    ...                       "lwf": {0: 31.1}})
    >>> [(r.name, r.n, r.rank_text or r.reason) for r in ranks]
    [('ewc', 3, '1'), ('finetune', 3, '2'), ('lwf', 1, 'needs >= 3 seeds')]
    >>> best_entries(ranks)
    ['ewc']

``rank_entries(entries, *, lower_is_better=True) -> list[EntryRank]``
    ``entries`` maps a name (any hashable: a strategy, a table row) to ``{seed: score}``; the
    result is one :class:`EntryRank` per entry, in the order of ``entries``. NaN and infinite
    scores (a run whose matrix lacks a cell) are left out of the entry; a score that is not a
    number raises :class:`ValueError` naming the entry and seed.
``best_entries(ranks) -> list``
    The names to show in bold: the one entry significantly better than every other ranked
    entry (rank ``"1"`` alone), or none.
``bootstrap_interval(values)``, ``paired_interval(a, b)``
    The two intervals below, for one entry and for one pair.

**Direction.** Every score of the benchmark is lower-is-better: the error metrics (MAE, RMSE,
iMAE, iRMSE: :data:`~uncle_bench.evaluation.specs.LOWER_IS_BETTER`), their Average Performance
(a mean of errors), their SPTO (the harmonic mean of two mean errors, paper Table 5) and Average
Forgetting (the signed relative growth of an error: negative, i.e. the earlier error fell,
beats positive). ``lower_is_better=False`` is for a score where higher is better: the
comparisons then run on the negated scores; means and intervals stay on the scores' scale.

**Interval of one entry** (percentile bootstrap over seeds). With the entry's finite scores
:math:`x_1, \dots, x_n` (seeds in ascending order), draw :math:`B` = :data:`RESAMPLES` index
vectors :math:`i^{(b)} \in \{1, \dots, n\}^n` uniformly with replacement, from
``numpy.random.default_rng(RESAMPLE_SEED).integers(0, n, size=(B, n))`` (so the resamples depend
only on :math:`n`, never on the other entries or their order), and

.. math::
    m_b = \frac{1}{n} \sum_{t=1}^{n} x_{i^{(b)}_t}, \qquad
    [\mathrm{low}, \mathrm{high}] = [\, q_{2.5}(m),\; q_{97.5}(m) \,]

with :math:`q_p` the :math:`p`-th percentile of :math:`m_1, \dots, m_B` by linear
interpolation between order statistics (``numpy.percentile``'s default): with
:math:`m_{(0)} \le \dots \le m_{(B-1)}` sorted, :math:`h = (B - 1)\,p / 100`,
:math:`j = \lfloor h \rfloor`, :math:`q_p = m_{(j)} + (h - j)(m_{(j+1)} - m_{(j)})`. One seed:
no interval (NaN). Identical scores give a point. With three seeds each constant resample has
probability 1/27 > 2.5 %, so the interval is :math:`[\min x, \max x]`.

*Computation.* :math:`m_b` depends only on how often each seed is drawn, so the resamples are
grouped by their count vectors :math:`c \in \mathbb{N}^n` (at most 126 distinct ones of the
10 000 for five seeds), each mean is computed once as :math:`x_1 + \frac{1}{n}\sum_t c_t
(x_t - x_1)` and the order statistics are read from the groups' cumulative counts. This equals
the formula above up to floating-point rounding (never in the sign of an exact 0: identical
values give exactly their value).

**Paired comparison.** For two ranked entries A and B with common seeds :math:`S`
(:math:`|S| \ge` :data:`MIN_SEEDS`), :math:`d_s = \sigma\,(x_{A,s} - x_{B,s})` for
:math:`s \in S`, :math:`\sigma = 1` when lower is better and :math:`-1` otherwise; the interval
of the mean paired difference :math:`\bar d` is the same bootstrap over :math:`d`. **A is
significantly better than B when that interval lies entirely below 0** (and B better than A when
it lies entirely above: the interval of B - A is the negation). Fewer common seeds: the pair is
not distinguishable. Pairing removes what moves every method together across seeds (the seed's
data order, say): two methods whose scores rise and fall together are told apart although their
marginal intervals overlap. With three common seeds, A is better than B exactly when it is
better at every one of them.

**Rank interval.** Entries with at least :data:`MIN_SEEDS` finite scores are ranked; the others
are listed with ``ranked=False`` and a ``reason`` (``"needs >= 3 seeds"``, ``"no value"``). With
:math:`K` ranked entries, :math:`b_A` of them significantly better than A and :math:`w_A`
significantly worse,

.. math::
    \mathrm{rank\_lo}(A) = 1 + b_A, \qquad \mathrm{rank\_hi}(A) = K - w_A

the ranks A can take in an order consistent with every significant pairwise comparison (the
rank confidence interval of pairwise tests, cf. Klein, Wright and Wieczorek, "A joint confidence
region for an overall ranking of populations", 2020). It shows as ``"1"`` when
``rank_lo == rank_hi`` and ``"1-2"`` otherwise: two entries share a rank unless the interval
of their paired difference excludes 0.

**Multiple comparisons.** The pairwise intervals are **not** adjusted: each is a 95 % interval
on its own, and with :math:`K(K-1)/2` pairs the chance that at least one separation is spurious
grows with :math:`K`. A Bonferroni level :math:`1 - 0.05/m` would put the percentiles in the
outer few resamples of :math:`B` for the 18 rows of a paper table; read the rank intervals as a
descriptive summary of the seeds, not as a joint test.

**Bold.** :func:`best_entries` gives the one entry with rank ``"1"`` alone when at least two
entries are ranked; when the best is indistinguishable from another entry (``"1-2"``), or fewer
than two entries are ranked, nothing is bold: an indistinguishable best is never bolded alone.
"""

from __future__ import annotations

import functools
import itertools
import math
import numbers
from dataclasses import dataclass
from typing import Hashable, Iterable, Mapping, Sequence

import numpy as np

__all__ = ["RESAMPLES", "RESAMPLE_SEED", "LEVEL", "MIN_SEEDS", "EntryRank", "rank_entries",
           "best_entries", "bootstrap_interval", "paired_interval"]

#: bootstrap resamples per interval (:math:`B`)
RESAMPLES = 10_000
#: the seed of the resampling generator (``numpy.random.default_rng``)
RESAMPLE_SEED = 0
#: the level of every interval
LEVEL = 0.95
#: the seeds an entry needs to be ranked, and a pair of entries in common to be compared
MIN_SEEDS = 3


@dataclass(frozen=True)
class EntryRank:
    """One entry's mean and interval over its ``n`` seeds (NaN interval for ``n < 2``) and its
    rank interval ``rank_lo``..``rank_hi`` among the ranked entries (``None`` and a ``reason``
    when the entry is not ranked)."""

    name: Hashable
    n: int
    mean: float
    low: float
    high: float
    rank_lo: int | None
    rank_hi: int | None
    ranked: bool
    reason: str = ""

    @property
    def rank_text(self) -> str:
        """``"1"``, ``"1-2"``, or ``""`` when the entry is not ranked."""
        if not self.ranked:
            return ""
        if self.rank_lo == self.rank_hi:
            return str(self.rank_lo)
        return f"{self.rank_lo}-{self.rank_hi}"


@functools.lru_cache(maxsize=64)
def _resamples(n: int, resamples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct count vectors of the resamples of ``n`` values (how often each value is
    drawn) and how many of the ``resamples`` have each."""
    idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    flat = (idx + n * np.arange(resamples)[:, None]).ravel()
    counts = np.bincount(flat, minlength=resamples * n).reshape(resamples, n)
    unique, weights = np.unique(counts, axis=0, return_counts=True)
    unique.flags.writeable = weights.flags.writeable = False
    return unique, weights


def _order_statistic(means: np.ndarray, cumulative: np.ndarray, position: int) -> float:
    """The ``position``-th (0-based) smallest resample mean: ``means`` sorted, ``cumulative``
    their cumulative counts."""
    return float(means[np.searchsorted(cumulative, position, side="right")])


def _percentile(means: np.ndarray, cumulative: np.ndarray, p: float) -> float:
    """:math:`q_p` by linear interpolation between order statistics (module docstring)."""
    last = int(cumulative[-1]) - 1
    h = last * p / 100.0
    j = math.floor(h)
    low = _order_statistic(means, cumulative, j)
    high = _order_statistic(means, cumulative, min(j + 1, last))
    return low + (h - j) * (high - low)


def _check(level: float, resamples: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"interval level must be in (0, 1), got {level!r}")
    if isinstance(resamples, bool) or not isinstance(resamples, numbers.Integral) or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")


def _interval(x: np.ndarray, level: float, resamples: int, seed: int) -> tuple[float, float]:
    if x.size < 2:
        return math.nan, math.nan
    counts, weights = _resamples(x.size, resamples, seed)
    means = x[0] + (counts * (x - x[0])).sum(axis=1) / x.size
    order = np.argsort(means, kind="stable")
    means, cumulative = means[order], np.cumsum(weights[order])
    return (_percentile(means, cumulative, 50.0 * (1.0 - level)),
            _percentile(means, cumulative, 50.0 * (1.0 + level)))


def bootstrap_interval(values: Sequence[float], *, level: float = LEVEL,
                       resamples: int = RESAMPLES, seed: int = RESAMPLE_SEED) -> tuple[float, float]:
    """The percentile bootstrap interval of the mean of ``values`` (module docstring), in the
    order given; ``(nan, nan)`` for fewer than two values."""
    _check(level, resamples)
    return _interval(np.asarray(values, dtype=np.float64), level, resamples, seed)


def _scores(name: Hashable, by_seed: Mapping[int, float]) -> dict[int, float]:
    """The finite scores of one entry, by seed in ascending order."""
    if not isinstance(by_seed, Mapping):
        raise ValueError(f"entry {name!r}: expected a mapping seed -> score, got "
                         f"{type(by_seed).__name__}")
    for seed in by_seed:
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
            raise ValueError(f"entry {name!r}: seed {seed!r} is not an integer")
    out = {}
    for seed in sorted(by_seed):
        value = by_seed[seed]
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"entry {name!r}: seed {seed!r} has score {value!r}, expected a "
                             "number")
        if math.isfinite(value):
            out[seed] = float(value)
    return out


def paired_interval(a: Mapping[int, float], b: Mapping[int, float], *,
                    lower_is_better: bool = True, min_seeds: int = MIN_SEEDS,
                    level: float = LEVEL, resamples: int = RESAMPLES,
                    seed: int = RESAMPLE_SEED) -> tuple[float, float] | None:
    """The bootstrap interval of the mean paired difference ``sigma * (a_s - b_s)`` over the
    common seeds with finite scores (module docstring): entirely below 0 means ``a`` is
    significantly better. ``None`` with fewer than ``min_seeds`` common seeds."""
    _check(level, resamples)
    a, b = _scores("a", a), _scores("b", b)
    return _paired(a, b, 1.0 if lower_is_better else -1.0, min_seeds, level, resamples, seed)


def _paired(a: dict[int, float], b: dict[int, float], sign: float, min_seeds: int, level: float,
            resamples: int, seed: int) -> tuple[float, float] | None:
    common = sorted(set(a) & set(b))
    if len(common) < min_seeds:
        return None
    d = sign * (np.array([a[s] for s in common]) - np.array([b[s] for s in common]))
    return _interval(d, level, resamples, seed)


def rank_entries(entries: Mapping[Hashable, Mapping[int, float]], *, lower_is_better: bool = True,
                 min_seeds: int = MIN_SEEDS, level: float = LEVEL, resamples: int = RESAMPLES,
                 seed: int = RESAMPLE_SEED) -> list[EntryRank]:
    """Mean, interval and rank interval of every entry (module docstring), in the order of
    ``entries``."""
    _check(level, resamples)
    if isinstance(min_seeds, bool) or not isinstance(min_seeds, numbers.Integral) or min_seeds < 2:
        raise ValueError(f"min_seeds must be an integer >= 2, got {min_seeds!r}")
    if not isinstance(entries, Mapping):
        raise ValueError(f"entries: expected a mapping name -> {{seed: score}}, got "
                         f"{type(entries).__name__}")
    scores = {name: _scores(name, by_seed) for name, by_seed in entries.items()}
    ranked = [name for name, s in scores.items() if len(s) >= min_seeds]
    better = {name: 0 for name in ranked}  # entries significantly better than the key
    worse = {name: 0 for name in ranked}  # entries significantly worse than the key
    sign = 1.0 if lower_is_better else -1.0
    for a, b in itertools.combinations(ranked, 2):
        interval = _paired(scores[a], scores[b], sign, min_seeds, level, resamples, seed)
        if interval is None:
            continue
        low, high = interval
        if high < 0.0:
            worse[a] += 1
            better[b] += 1
        elif low > 0.0:
            worse[b] += 1
            better[a] += 1
    out = []
    for name, s in scores.items():
        x = np.array(list(s.values()), dtype=np.float64)
        mean = float(x.mean()) if x.size else math.nan
        low, high = _interval(x, level, resamples, seed)
        if name in better:
            out.append(EntryRank(name, x.size, mean, low, high, 1 + better[name],
                                 len(ranked) - worse[name], True))
        else:
            reason = "no value" if x.size == 0 else f"needs >= {min_seeds} seeds"
            out.append(EntryRank(name, x.size, mean, low, high, None, None, False, reason))
    return out


def best_entries(ranks: Iterable[EntryRank]) -> list[Hashable]:
    """The names to bold: the one entry ranked ``"1"`` alone among at least two ranked entries;
    ``[]`` when the best is indistinguishable from another entry or fewer than two are ranked."""
    ranked = [r for r in ranks if r.ranked]
    if len(ranked) < 2:
        return []
    return [r.name for r in ranked if r.rank_lo == r.rank_hi == 1]
