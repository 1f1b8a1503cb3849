"""Significance tests between two agents over training seeds (appendix D, Table "p-value").

The paper reports one p-value per pair of agents "of the learning curves"
without naming the test. Points of one learning curve are not independent
samples, so the tests here take one score per training seed and agent (e.g.
the mean return over a run's episodes, its final evaluation score, or its mean
CLEVER-Q) and compare the two sets of seeds:

- Welch's t-test (unequal variances): are the means different?
- the Mann-Whitney U test: is a score of one agent stochastically larger than
  one of the other? It needs no normality, which matters for returns that
  pile up at a target or a cap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from resilbench.errors import ConfigError
from resilbench.metrics.intervals import as_1d, finite_or_none

Alternative = Literal["two-sided", "greater", "less"]


@dataclass(frozen=True)
class SignificanceTest:
    """p-values of two tests comparing agent A's per-seed scores with agent B's."""

    welch_t: float
    welch_p: float
    #: U statistic of A (pairs where A's score is larger, ties counting one half)
    mannwhitney_u: float
    mannwhitney_p: float
    mean_a: float
    mean_b: float
    n_a: int
    n_b: int
    #: "greater": the hypothesis that A scores higher than B
    alternative: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "welch_t": finite_or_none(self.welch_t),
            "welch_p": finite_or_none(self.welch_p),
            "mannwhitney_u": self.mannwhitney_u,
            "mannwhitney_p": finite_or_none(self.mannwhitney_p),
            "mean_a": self.mean_a,
            "mean_b": self.mean_b,
            "n_a": self.n_a,
            "n_b": self.n_b,
            "alternative": self.alternative,
        }


def significance_test(
    scores_a: ArrayLike, scores_b: ArrayLike, *, alternative: Alternative = "two-sided"
) -> SignificanceTest:
    """Welch's t-test and the Mann-Whitney U test on per-seed scores of two agents.

    Both use scipy (``ttest_ind(equal_var=False)``, ``mannwhitneyu`` with its
    exact distribution for small samples without ties). Welch's p-value is NaN
    when both samples are constant.
    """
    from scipy import stats

    if alternative not in ("two-sided", "greater", "less"):
        raise ConfigError(f"alternative must be 'two-sided', 'greater' or 'less', got {alternative!r}")
    a = as_1d(scores_a, "scores_a")
    b = as_1d(scores_b, "scores_b")
    if a.size < 2 or b.size < 2:
        raise ConfigError(f"need at least 2 seeds per agent, got {a.size} and {b.size}")
    with np.errstate(invalid="ignore", divide="ignore"):
        welch = stats.ttest_ind(a, b, equal_var=False, alternative=alternative)
    mw = stats.mannwhitneyu(a, b, alternative=alternative)
    return SignificanceTest(
        welch_t=float(welch.statistic),
        welch_p=float(welch.pvalue),
        mannwhitney_u=float(mw.statistic),
        mannwhitney_p=float(mw.pvalue),
        mean_a=float(a.mean()),
        mean_b=float(b.mean()),
        n_a=int(a.size),
        n_b=int(b.size),
        alternative=alternative,
    )
