"""Confidence intervals without scipy: Student-t, Welch and Wilson, and the t quantile.

`mean_interval` (the Student-t interval of a mean), `difference_interval` (Welch's interval of
a difference of two means: the effect of one trained variant over another across training
seeds) and `wilson_interval` (a proportion: episode success over episodes) return an
`Interval`; `clip_interval` clips one to a metric's range (`mapf_experiment.stats`). The
Student-t quantile they need is computed exactly from the closed-form t distribution for
integer degrees of freedom (`t_quantile`), so that the package does not depend on scipy.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import operator
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

# above this many degrees of freedom the t quantile comes from its expansion in the normal
# quantile (error below 1e-12 there) instead of the closed form, whose cost grows with df
_SERIES_MAX_DF = 2000


@dataclass(frozen=True)
class Interval:
    """A mean with a two-sided confidence interval [low, high].

    `method` is ``"t"`` (Student-t interval of a mean), ``"welch"`` (Welch's interval of a
    difference of two means), ``"wilson"`` (Wilson score interval of
    a proportion) or ``"none"`` (no interval could be formed, e.g. from one sample; low and
    high are nan).
    """

    mean: float
    low: float
    high: float
    n: int
    confidence: float
    method: str

    @property
    def half_width(self) -> float:
        """Half the interval's width, (high - low) / 2; nan when there is no interval.

        The Wilson interval is not symmetric about its mean, so this is not always
        mean - low.
        """
        return (self.high - self.low) / 2

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (for JSON or CSV output)."""
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------------------------
# quantiles


def _check_probability(value: float, name: str) -> float:
    """`value` as a float, or ValueError unless it lies strictly between 0 and 1."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number in (0, 1), got {value!r}")
    value = float(value)
    if not 0.0 < value < 1.0:  # also false for nan
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return value


def _check_count(value: int, name: str, minimum: int) -> int:
    """`value` as an int, or ValueError unless it is an integer >= `minimum`."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    return value


def normal_quantile(p: float) -> float:
    """The standard normal quantile Φ⁻¹(p), for p in (0, 1).

    Found by bisection on the upper tail ½·erfc(x/√2), which keeps full relative precision far
    into the tails, down to the last representable float.
    """
    p = _check_probability(p, "p")
    tail = min(p, 1.0 - p)
    if tail == 0.5:
        return 0.0
    low, high = 0.0, 40.0  # the upper tail at 40 (1e-350) is below every positive float
    while True:
        middle = 0.5 * (low + high)
        if middle in (low, high):
            break
        if 0.5 * math.erfc(middle / math.sqrt(2.0)) > tail:
            low = middle
        else:
            high = middle
    return middle if p > 0.5 else -middle


def _t_upper_tail(u: float, df: int) -> float:
    """P(T > t) for T ~ Student-t with integer `df` >= 2, at t = √df·cot(u), u in (0, π/2].

    With θ = atan(t/√df) = π/2 - u, the closed form (Abramowitz & Stegun 26.7.3-4) of
    A = P(|T| < t) is a finite series in sin θ and cos θ: for even df
    A = sin θ · Σ_{k<df/2} a_k cos^{2k} θ with a_k = (2k-1)!!/(2k)!!, for odd df
    A = (2/π)(θ + sin θ · Σ_{k<(df-1)/2} d_k cos^{2k+1} θ) with d_k = (2k)!!/(2k+1)!!.
    The tail is (1 - A)/2. Far in the tail 1 - A cancels, so there it is summed instead as
    the rest of the infinite series, whose full sum is exactly 1 (the series of 1/√(1-x) and
    of arcsin(x)/√(1-x²)): all terms positive, full relative precision.
    """
    sin_theta, cos_theta = math.cos(u), math.sin(u)
    x = cos_theta * cos_theta
    even = df % 2 == 0
    n_terms = df // 2 if even else (df - 1) // 2
    term = 1.0 if even else cos_theta  # a_0 · cos^0 θ, or d_0 · cos^1 θ
    total = 0.0
    for k in range(n_terms):
        total += term
        term *= x * ((2 * k + 1) / (2 * k + 2) if even else (2 * k + 2) / (2 * k + 3))
    one_minus_a = 1.0 - sin_theta * total if even else (2 / math.pi) * (u - sin_theta * total)
    if one_minus_a >= 0.02:  # cancellation costs at most two digits
        return 0.5 * one_minus_a
    rest, k = 0.0, n_terms
    while term > 0.0 and term > 1e-17 * rest * (1.0 - x):  # what is left is < term / (1 - x)
        rest += term
        term *= x * ((2 * k + 1) / (2 * k + 2) if even else (2 * k + 2) / (2 * k + 3))
        k += 1
    return 0.5 * sin_theta * rest * (1.0 if even else 2 / math.pi)


def _t_quantile_series(tail: float, df: int) -> float:
    """The t > 0 with P(T > t) = `tail` (< 0.5), by bisection on the angle u = acot(t/√df).

    Bisecting u rather than t keeps full relative precision for huge t (tiny u); the bisection
    is geometric while the bracket spans more than a factor 2, then arithmetic, and runs until
    the bracket holds two adjacent floats.
    """
    if df == 1:  # Cauchy: P(T > t) = u/π exactly
        return 1.0 / math.tan(math.pi * tail)
    low, high = 1e-300, math.pi / 2  # P(T > t) is increasing in u
    while True:
        middle = math.sqrt(low * high) if high > 2.0 * low else 0.5 * (low + high)
        if middle <= low or middle >= high:
            break
        if _t_upper_tail(middle, df) < tail:
            low = middle
        else:
            high = middle
    u = 0.5 * (low + high)
    return math.sqrt(df) * math.cos(u) / math.sin(u)


def _t_quantile_expansion(z: float, df: int) -> float:
    """The t quantile from the normal quantile z, Cornish-Fisher expansion to df⁻⁴.

    The expansion is Abramowitz & Stegun 26.7.5; it is used only for large df, where the error is
    below 1e-12.
    """
    z2 = z * z
    g1 = (z2 + 1) * z / 4
    g2 = ((5 * z2 + 16) * z2 + 3) * z / 96
    g3 = (((3 * z2 + 19) * z2 + 17) * z2 - 15) * z / 384
    g4 = ((((79 * z2 + 776) * z2 + 1482) * z2 - 1920) * z2 - 945) * z / 92160
    return z + (g1 + (g2 + (g3 + g4 / df) / df) / df) / df


@functools.lru_cache(maxsize=1024)
def _t_quantile(p: float, df: int) -> float:
    tail = min(p, 1.0 - p)
    if tail == 0.5:
        return 0.0
    if df > _SERIES_MAX_DF:
        t = _t_quantile_expansion(normal_quantile(1.0 - tail), df)
    else:
        t = _t_quantile_series(tail, df)
    return t if p > 0.5 else -t


def t_quantile(p: float, df: int) -> float:
    """The Student-t quantile: the t with P(T <= t) = p, T having `df` degrees of freedom.

    Exact to about 1e-12 relative for integer df >= 1 and p in (0, 1): the closed-form t CDF
    for integer df (a finite trigonometric series in θ = atan(t/√df), one form for odd df,
    one for even) is inverted by bisection. For df above 2000 the Cornish-Fisher expansion in
    the normal quantile is used instead (the same accuracy at a fraction of the cost), so that
    the quantile approaches the normal one, 1.95996... at p = 0.975, as df grows.
    """
    p = _check_probability(p, "p")
    df = _check_count(df, "df", 1)
    return _t_quantile(p, df)


# --------------------------------------------------------------------------------------------
# intervals


def check_confidence(confidence: float) -> float:
    """`confidence` as a float, or ValueError unless it lies strictly between 0 and 1."""
    return _check_probability(confidence, "confidence")


def mean_interval(values: Iterable[float], confidence: float = 0.95) -> Interval:
    """The Student-t confidence interval of the mean of `values`.

    mean ± t_{(1+confidence)/2, n-1} · s/√n, with s the sample standard deviation. Constant
    values give a zero-width interval at that value. One value has no interval: its low and
    high are nan and its method is ``"none"``, so that a single sample is never shown with a
    spurious zero width. Empty or non-finite values raise ValueError.
    """
    confidence = check_confidence(confidence)
    array = np.asarray(list(values), dtype=float)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"values must be a non-empty sequence of numbers, got shape "
                         f"{array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("values must all be finite (no nan or inf)")
    n = int(array.size)
    if np.all(array == array[0]):  # exact: no rounding in the mean or a tiny spurious s
        mean = float(array[0])
        if n == 1:
            return Interval(mean, math.nan, math.nan, n, confidence, "none")
        return Interval(mean, mean, mean, n, confidence, "t")
    mean = float(array.mean())
    half = t_quantile((1 + confidence) / 2, n - 1) * float(array.std(ddof=1)) / math.sqrt(n)
    return Interval(mean, mean - half, mean + half, n, confidence, "t")


def difference_interval(first: Iterable[float], second: Iterable[float],
                        confidence: float = 0.95) -> Interval:
    """Welch's t interval of mean(first) - mean(second), two independent samples.

    The half width is t_{(1+confidence)/2, df} · √(s₁²/n₁ + s₂²/n₂) with the
    Welch-Satterthwaite df rounded down (never narrower than the fractional df's). Used for
    the effect of one trained variant over another across training seeds; `n` is the
    smaller sample. Two constant samples give a zero-width interval; a sample of one value
    gives no interval (method ``"none"``, low and high nan). ValueError as `mean_interval`.
    """
    confidence = check_confidence(confidence)
    samples = [np.asarray(list(values), dtype=float) for values in (first, second)]
    a, b = (mean_interval(x, confidence) for x in samples)
    mean = a.mean - b.mean
    n = min(a.n, b.n)
    if n < 2:
        return Interval(mean, math.nan, math.nan, n, confidence, "none")
    variances = [float(x.var(ddof=1)) / x.size for x in samples]
    total = sum(variances)
    if total == 0:
        return Interval(mean, mean, mean, n, confidence, "welch")
    df = total ** 2 / sum(v ** 2 / (x.size - 1) for v, x in zip(variances, samples,
                                                                 strict=True))
    half = t_quantile((1 + confidence) / 2, max(1, math.floor(df))) * math.sqrt(total)
    return Interval(mean, mean - half, mean + half, n, confidence, "welch")


def wilson_interval(successes: float, n: int, confidence: float = 0.95) -> Interval:
    """The Wilson score interval of a proportion: `successes` out of `n` trials.

    Unlike the normal (Wald) interval it stays inside [0, 1] and keeps its coverage near 0
    and 1, which matters for success rates that are often 0 or 1. The mean is successes / n.
    """
    confidence = check_confidence(confidence)
    n = _check_count(n, "n", 1)
    if isinstance(successes, bool) or not isinstance(successes, numbers.Real):
        raise ValueError(f"successes must be a number in [0, n], got {successes!r}")
    successes = float(successes)
    if not 0.0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes!r}")
    z = normal_quantile((1 + confidence) / 2)
    rate = successes / n
    scale = 1 + z * z / n
    centre = (rate + z * z / (2 * n)) / scale
    half = z / scale * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return Interval(rate, low, high, n, confidence, "wilson")


def clip_interval(low: float, high: float, bounds: tuple[float, float]) -> tuple[float, float]:
    """[low, high] clipped to the metric's range `bounds` (a nan bound stays nan)."""
    lowest, highest = bounds
    if not math.isnan(low):
        low = min(max(low, lowest), highest)
    if not math.isnan(high):
        high = max(min(high, highest), lowest)
    return low, high
