"""How sure a finding is: bootstrap intervals of a mean and the verdict they give.

- ``bootstrap_interval``: the interval of a mean over categories (items
  resampled within each category, as Table 1's mean row averages them).
- ``cluster_bootstrap_interval``: the same when items come in clusters (the
  views of one chair), resampling whole clusters.
- ``verdict``, ``intervals_verdict``: "holds", "fails" or "within the noise".

Read beside notebooks/04 (the findings' margins, section 8) and 06 (the
coverage over chairs); ``pix3d`` uses them for Table 4 (notebook 07).
"""

from __future__ import annotations

import numpy as np

from lmnet_lib.utils.validation import check_positive_int

CONFIDENCE = 0.95  # the bootstrap intervals of the findings' margins and of the coverage


def bootstrap_interval(
    values, categories=None, n_resamples: int = 2000, level: float = CONFIDENCE, seed: int = 0
) -> tuple:
    """Percentile bootstrap interval of the mean of ``values`` over categories.

    Args:
        values: (P,) one number per item (e.g. a per-image margin between two models).
        categories: [P] the items' categories; each resample draws, with replacement, as many items of each
            category as it has, and averages the category means (the mean row of Table 1). None: one category.
        n_resamples: bootstrap resamples. level: the interval's coverage. seed: the resampling's seed.

    Returns:
        (low, high) floats.

    The interval says how much the mean moves when other items of the same kind are drawn: a margin whose
    interval excludes 0 is not an accident of the few shapes scored.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError(f"values: expected a non-empty (P,) array, got shape {values.shape}")
    categories = ["all"] * len(values) if categories is None else list(categories)
    if len(categories) != len(values):
        raise ValueError(f"categories: expected {len(values)} names, one per value, got {len(categories)}")
    check_positive_int(n_resamples, "n_resamples")
    if not 0 < level < 1:
        raise ValueError(f"level: expected a number between 0 and 1, got {level!r}")
    rng = np.random.default_rng(seed)
    groups = [values[[i for i, c in enumerate(categories) if c == name]] for name in sorted(set(categories))]
    means = np.zeros(n_resamples)
    for group in groups:
        draws = rng.integers(0, len(group), size=(n_resamples, len(group)))
        means += group[draws].mean(axis=1)
    means /= len(groups)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def verdict(margin: float, interval: tuple | None = None, spread: float | None = None) -> str:
    """ "holds", "fails" or "within the noise" for a margin that is positive where the finding holds.

    With an interval (the bootstrap over items): holds when all of it is above 0, fails when all of it is
    below, else within the noise. With a spread (the seed standard deviation): holds when the margin exceeds
    it, fails when it is below minus it, else within the noise. With neither (one run, or the paper):
    the margin's sign.
    """
    if interval is not None:
        low, high = interval
        return "holds" if low > 0 else "fails" if high < 0 else "within the noise"
    if spread is not None:
        return "holds" if margin > spread else "fails" if margin < -spread else "within the noise"
    return "holds" if margin > 0 else "fails"


def intervals_verdict(larger: tuple | None, smaller: tuple | None) -> str | None:
    """ "holds" when the interval of the number that should be larger lies wholly above the other's, "fails" when
    it lies wholly below, "within the noise" when they overlap; None without both intervals.

    Args:
        larger, smaller: (low, high) intervals (e.g. the coverage of back views and of front views).
    """
    if not larger or not smaller:
        return None
    return "holds" if larger[0] > smaller[1] else "fails" if larger[1] < smaller[0] else "within the noise"


def cluster_bootstrap_interval(
    values, clusters, n_resamples: int = 2000, level: float = CONFIDENCE, seed: int = 0
) -> tuple:
    """Percentile bootstrap interval of the mean of ``values`` when the items come in clusters.

    Args:
        values: (P,) one number per item (e.g. the coverage of one image's samples).
        clusters: [P] the cluster of each item (e.g. the chair an image shows); each resample draws whole
            clusters with replacement, as many as there are, and takes the mean over all their items.
        n_resamples, level, seed: as in ``bootstrap_interval``.

    Returns:
        (low, high) floats.

    The views of one chair are not independent draws: resampling images would make five chairs look like a
    hundred. Resampling chairs says how the mean moves when other chairs are drawn.
    """
    values = np.asarray(values, dtype=np.float64)
    clusters = list(clusters)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError(f"values: expected a non-empty (P,) array, got shape {values.shape}")
    if len(clusters) != len(values):
        raise ValueError(f"clusters: expected {len(values)} labels, one per value, got {len(clusters)}")
    check_positive_int(n_resamples, "n_resamples")
    names = sorted(set(clusters), key=str)
    members = [[i for i, c in enumerate(clusters) if c == name] for name in names]
    sums = np.array([values[m].sum() for m in members])
    counts = np.array([len(m) for m in members], dtype=np.float64)
    draws = np.random.default_rng(seed).integers(0, len(names), size=(n_resamples, len(names)))
    means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def t_interval(values, level: float = 0.95) -> tuple:
    """The mean of a few numbers (one per seed) with its Student-t interval (n - 1 degrees of freedom)."""
    from scipy import stats

    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or len(values) < 2:
        raise ValueError(f"values: expected at least 2 numbers (one per seed), got {values.tolist()}")
    half = stats.t.ppf((1 + level) / 2, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return float(values.mean()), (float(values.mean() - half), float(values.mean() + half))
