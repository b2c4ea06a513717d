"""Resampling schemes for particle filters, on one inverse-CDF primitive.

Recommended import::

    from ijpf_drake.core import resampling
    ancestors = resampling.resample("stratified", weights, rng=rng)

Every scheme has the same signature::

    scheme(weights, m=None, *, rng) -> np.ndarray  # int64 indices, shape (m,)

``weights`` is a 1-D array of finite, non-negative numbers with a positive
sum; it need not be normalised. ``m`` is the number of indices to draw (the
number of particles ``len(weights)`` when ``None``). ``rng`` is a
:class:`numpy.random.Generator`; nothing here touches the global
``numpy.random`` state. The result holds indices into ``weights`` (the
ancestors of the resampled particles); a particle of zero weight is never
drawn. Bad weights raise :class:`ValueError` with the offending value.

All four schemes are the same primitive, :func:`inverse_cdf`, applied to a
different set of sorted uniforms in ``[0, 1)``:

``stratified`` (the default; the paper's)
    one uniform in each of the ``m`` strata ``[j/m, (j+1)/m)``. Unbiased, and
    the count of particle ``n`` lies between ``floor(m w_n) - 1`` and
    ``ceil(m w_n) + 1``. It is the default because it is what the paper uses,
    its variance is never larger than multinomial's, and unlike systematic
    resampling its strata are independent, so it has no pathological
    orderings.
``systematic``
    one uniform shared by all strata, ``(j + U)/m``. Lowest variance in
    practice, count within ``floor(m w_n)`` and ``ceil(m w_n)``.
``multinomial``
    ``m`` independent uniforms, sorted in O(m) through normalised cumulative
    exponential spacings. Highest variance; here for reference.
``residual``
    ``floor(m w_n)`` deterministic copies of particle ``n``, and the remaining
    ``m - sum floor(m w_n)`` indices by multinomial resampling of the
    residual weights ``m w_n - floor(m w_n)``.

:data:`SCHEMES` maps each name to its function; :func:`resample` dispatches
by name and rejects an unknown one with :class:`ValueError` listing the known
names.

Weights stay in log space until they are normalised:
:func:`normalise_log_weights` does the log-sum-exp normalisation (it works
when every log weight is hugely negative, and refuses NaN, ``+inf`` and an
all ``-inf`` vector), and :func:`effective_sample_size` gives
``(sum w)^2 / sum w^2``, which lies in ``[1, N]``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = [
    "SCHEMES",
    "DEFAULT_SCHEME",
    "effective_sample_size",
    "inverse_cdf",
    "multinomial",
    "normalise_log_weights",
    "resample",
    "residual",
    "stratified",
    "systematic",
    "validate_weights",
]

DEFAULT_SCHEME = "stratified"


def validate_weights(weights) -> np.ndarray:
    """Return ``weights`` as a float64 1-D array, or raise ValueError.

    The weights must be one-dimensional, non-empty, finite, non-negative and
    have a positive sum. They are not normalised.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(
            f"weights must be a non-empty 1-D array, got shape {w.shape!r}"
        )
    if not np.all(np.isfinite(w)):
        bad = w[~np.isfinite(w)][0]
        raise ValueError(f"weights must be finite, got a weight of {bad!r}")
    if np.any(w < 0.0):
        bad = w[w < 0.0][0]
        raise ValueError(f"weights must be non-negative, got a weight of {bad!r}")
    total = w.sum()
    if not total > 0.0:
        raise ValueError(f"weights must have a positive sum, got a sum of {total!r}")
    return w


def _validate_m(m, n: int) -> int:
    if m is None:
        return n
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
        raise ValueError(f"m must be a positive integer or None, got {m!r}")
    return int(m)


def _validate_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
    return rng


def inverse_cdf(sorted_uniforms, weights) -> np.ndarray:
    """Indices ``a_j`` with ``W_{a_j - 1} <= U_j < W_{a_j}``, the normalised CDF.

    ``sorted_uniforms`` is a non-decreasing 1-D array in ``[0, 1)``;
    ``weights`` is validated as in :func:`validate_weights` and normalised
    here. A zero-weight index is never returned. Returns int64 indices of the
    same length as ``sorted_uniforms``.
    """
    w = validate_weights(weights)
    su = np.asarray(sorted_uniforms, dtype=np.float64)
    if su.ndim != 1:
        raise ValueError(f"sorted_uniforms must be 1-D, got shape {su.shape!r}")
    if su.size and (not np.all(np.isfinite(su)) or su[0] < 0.0 or su[-1] >= 1.0):
        raise ValueError(
            "sorted_uniforms must lie in [0, 1), got the range "
            f"[{su.min()!r}, {su.max()!r}]"
        )
    if su.size > 1 and np.any(np.diff(su) < 0.0):
        raise ValueError("sorted_uniforms must be sorted in non-decreasing order")
    cdf = np.cumsum(w)
    # Dividing by the last entry makes the CDF end at exactly 1.0, reached at
    # the last particle of positive weight, so a uniform < 1 never lands on a
    # trailing zero-weight particle.
    cdf /= cdf[-1]
    return np.searchsorted(cdf, su, side="right").astype(np.int64)


def stratified(weights, m=None, *, rng) -> np.ndarray:
    """Stratified resampling: one uniform in each stratum ``[j/m, (j+1)/m)``."""
    w = validate_weights(weights)
    m = _validate_m(m, w.size)
    rng = _validate_rng(rng)
    uniforms = (np.arange(m) + rng.random(m)) / m
    return inverse_cdf(np.minimum(uniforms, np.nextafter(1.0, 0.0)), w)


def systematic(weights, m=None, *, rng) -> np.ndarray:
    """Systematic resampling: one uniform shared by all strata, ``(j + U)/m``."""
    w = validate_weights(weights)
    m = _validate_m(m, w.size)
    rng = _validate_rng(rng)
    uniforms = (np.arange(m) + rng.random()) / m
    return inverse_cdf(np.minimum(uniforms, np.nextafter(1.0, 0.0)), w)


def _sorted_uniforms(m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` sorted independent uniforms in O(m): normalised exponential spacings."""
    spacings = np.cumsum(rng.exponential(size=m + 1))
    return np.minimum(spacings[:-1] / spacings[-1], np.nextafter(1.0, 0.0))


def multinomial(weights, m=None, *, rng) -> np.ndarray:
    """Multinomial resampling: ``m`` independent draws from the weights."""
    w = validate_weights(weights)
    m = _validate_m(m, w.size)
    rng = _validate_rng(rng)
    return inverse_cdf(_sorted_uniforms(m, rng), w)


def residual(weights, m=None, *, rng) -> np.ndarray:
    """Residual resampling: ``floor(m w_n)`` copies, multinomial for the rest."""
    w = validate_weights(weights)
    m = _validate_m(m, w.size)
    rng = _validate_rng(rng)
    scaled = m * (w / w.sum())
    copies = np.floor(scaled).astype(np.int64)
    deterministic = np.repeat(np.arange(w.size, dtype=np.int64), copies)
    n_rest = m - deterministic.size
    if n_rest <= 0:
        return deterministic[:m]
    remainder = scaled - copies
    if not remainder.sum() > 0.0:
        # Rounding left no fractional mass although a few draws remain: draw
        # them from the weights themselves.
        remainder = w
    rest = inverse_cdf(_sorted_uniforms(n_rest, rng), remainder)
    return np.concatenate([deterministic, rest])


SCHEMES: dict[str, Callable[..., np.ndarray]] = {
    "stratified": stratified,
    "systematic": systematic,
    "multinomial": multinomial,
    "residual": residual,
}


def check_scheme(name) -> str:
    """Return ``name`` if it is a key of :data:`SCHEMES`, else raise ValueError."""
    if name not in SCHEMES:
        raise ValueError(
            f"unknown resampling scheme {name!r}; expected one of {sorted(SCHEMES)!r}"
        )
    return name


def resample(name, weights, m=None, *, rng) -> np.ndarray:
    """Resample with the scheme called ``name`` (a key of :data:`SCHEMES`)."""
    return SCHEMES[check_scheme(name)](weights, m, rng=rng)


def normalise_log_weights(log_weights) -> tuple[np.ndarray, float]:
    """Normalise log weights by log-sum-exp.

    Returns ``(w, log_normaliser)`` with ``w = exp(log_weights -
    log_normaliser)`` summing to one and ``log_normaliser =
    log(sum(exp(log_weights)))``. Entries of ``-inf`` get weight zero.
    Works when every entry is very negative (say -1e5), where the plain
    exponential underflows. Raises ValueError for a non-1-D or empty input,
    for NaN or ``+inf`` entries, and when every entry is ``-inf``.
    """
    lw = np.asarray(log_weights, dtype=np.float64)
    if lw.ndim != 1 or lw.size == 0:
        raise ValueError(
            f"log_weights must be a non-empty 1-D array, got shape {lw.shape!r}"
        )
    if np.any(np.isnan(lw)):
        raise ValueError(f"log_weights contain NaN at index {int(np.flatnonzero(np.isnan(lw))[0])!r}")
    if np.any(lw == np.inf):
        raise ValueError(
            f"log_weights contain +inf at index {int(np.flatnonzero(lw == np.inf)[0])!r}"
        )
    top = lw.max()
    if top == -np.inf:
        raise ValueError("log_weights are all -inf: no particle has positive weight")
    w = np.exp(lw - top)
    total = w.sum()
    w /= total
    return w, float(top + np.log(total))


def effective_sample_size(weights) -> float:
    """Effective sample size ``(sum w)^2 / sum w^2`` of (unnormalised) weights.

    Lies in ``[1, N]``: N for equal weights, 1 when a single particle holds all
    the weight. The weights are validated as in :func:`validate_weights`.
    """
    w = validate_weights(weights)
    w = w / w.max()
    ess = w.sum() ** 2 / np.dot(w, w)
    return float(min(max(ess, 1.0), w.size))
