"""Numba kernels behind :class:`ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter`.

Private: use the filter. The functions are importable for the tests.

A particle is a vector of ``D`` numbers: the ``m * d`` entries of an inverse
Jacobian ``rho`` (row-major: entry ``(k, c)`` at ``k * d + c``), then, when the
noise is learnt, the ``d`` logarithms ``log lambda_c`` of the noise scales.
The cloud is a ``(D, N)`` float64 array ``x`` (entry-major, so that the passes
over the particles vectorise).

The model is the forward one, with the noise where it is::

    chi = J (u + e) + n,   J = pinv(rho) = rho^T (rho rho^T)^-1   (d, m),
    e ~ N(0, sigma^2 I),   n ~ N(0, diag(lambda_c * var_c)),

so that a move's POM delta has the covariance ``S = sigma^2 J J^T +
diag(lambda_c var_c)`` of the particle: the motors' own noise ``e`` moves
the POM along the directions the hand moves it in (a weak direction gets
little of it), the POM's noise ``n`` is on every entry (``var_c`` the POM
delta's noise variance per entry, ``lambda_c >= 1`` its scale: the plant's
own unrepeatability on top of the camera's). The commanded motor move ``u``
is the regressor; ``J = rho^-1`` for ``d = m``, and ``rho`` must have full
row rank (``m <= d``). The log likelihood of every
move seen, each weighted by ``t`` (1 for a move folded in, the tempering
exponent for the one being folded in), depends on the data only through
``scc = sum t chi chi^T`` (d, d), ``suc = sum t u chi^T`` (m, d), ``suu =
sum t u u^T`` (m, m) and ``st = sum t``::

    R = scc - J suc - suc^T J^T + J suu J^T      (sum t r r^T, r = chi - J u)
    log L = -tr(S^-1 R) / 2 - st log det S / 2

which costs O(d^3 + d m^2) per particle, whatever the number of moves (with
``sigma = 0``, ``S`` is diagonal and the sum runs over the entries alone).

The prior of each row ``rho_k`` is a two-component scale mixture about the
prior mean ``mu_k`` with per-entry std ``std_k``: weight ``1 - eps`` on
``N(mu_k, std_k^2)`` and ``eps`` on ``N(mu_k, (c std_k)^2)`` (``eps = 0``: the
plain Gaussian); ``log lambda_c`` is exponential with mean ``noise_prior_scale``,
cut at ``log_lambda_max``.

The Markov moves: :func:`metropolis` (a Gaussian in ``rho``, fitted to the
cloud, or a random walk), :func:`metropolis_forward` (``J`` from the
likelihood's Gaussian, ``rho = pinv(J)``; its docstring derives the change
of variables ``|det dJ/drho| = det(rho rho^T)^(-d)``) and, for ``d > m``,
:func:`metropolis_mixture` (an independence mixture of the prior and
Gaussians in ``rho`` and in ``J``). Each leaves the target of its statistics
invariant (``tests/core/test_tempered_filter*.py`` check them on posteriors
known on a grid or by importance sampling).

Random numbers come from the counter-based generator of
:mod:`ijpf_drake.core._filter_kernels` (a pure function of a per-call key
and the particle index), so results do not depend on the thread count.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ijpf_drake.core._filter_kernels import exp_nonpositive, hash_seed, normal_pair, uniform53

_JIT = {"cache": True, "error_model": "numpy"}

_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
"""LLVM's fast-math flags but ``nnan`` and ``ninf``: the kernels mark a singular particle
with NaN and an impossible one with ``-inf``, which must compare as such."""

CHUNK = 256
"""Particles per parallel work item."""


@njit(fastmath=_FAST, inline="always", **_JIT)
def fast_log(x):
    """``log(x)`` for a positive normal float64 (relative error about 1e-12), vectorisable.

    ``x = 2^e m`` with ``m`` in ``[sqrt(1/2), sqrt(2))``; ``log m = 2 atanh(s)``,
    ``s = (m - 1) / (m + 1)``, by its series to ``s^15`` (``|s| <= 0.172``).
    """
    bits = np.float64(x).view(np.int64)
    exponent = ((bits >> 52) & 0x7FF) - 1023
    mantissa = np.int64((bits & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000).view(np.float64)
    if mantissa > 1.4142135623730951:
        mantissa *= 0.5
        exponent += 1
    s = (mantissa - 1.0) / (mantissa + 1.0)
    s2 = s * s
    series = 1.0 + s2 * (1.0 / 3 + s2 * (0.2 + s2 * (1.0 / 7 + s2 * (1.0 / 9 + s2 * (
        1.0 / 11 + s2 * (1.0 / 13 + s2 * (1.0 / 15)))))))
    return exponent * 0.6931471805599453 + 2.0 * s * series


@njit(fastmath=_FAST, inline="always", **_JIT)
def _inverse_three(values, inverse):
    """``inverse`` (3, 3) = the inverse of the row-major 3 x 3 ``values`` by its adjugate;
    False (and ``inverse`` untouched) if it is singular."""
    a, b, c = values[0], values[1], values[2]
    e, f, g = values[3], values[4], values[5]
    h, k, q = values[6], values[7], values[8]
    c00 = f * q - g * k
    c01 = g * h - e * q
    c02 = e * k - f * h
    det = a * c00 + b * c01 + c * c02
    norm2 = a * a + b * b + c * c + e * e + f * f + g * g + h * h + k * k + q * q
    if not abs(det) > 1e-12 * norm2 * np.sqrt(norm2):
        return False
    scale = 1.0 / det
    inverse[0, 0] = c00 * scale
    inverse[0, 1] = (c * k - b * q) * scale
    inverse[0, 2] = (b * g - c * f) * scale
    inverse[1, 0] = c01 * scale
    inverse[1, 1] = (a * q - c * h) * scale
    inverse[1, 2] = (c * e - a * g) * scale
    inverse[2, 0] = c02 * scale
    inverse[2, 1] = (b * h - a * k) * scale
    inverse[2, 2] = (a * f - b * e) * scale
    return True


@njit(fastmath=_FAST, inline="always", **_JIT)
def forward_jacobian(values, m, d, jacobian, gram):
    """``jacobian`` (d, m) = ``pinv(rho)`` of the particle ``values``; False if singular.

    ``rho rho^T`` (m, m) is inverted in place in ``gram`` by Gauss-Jordan
    elimination with partial pivoting; a 3 x 3 ``rho`` is inverted by its
    adjugate instead (singular where ``|det rho| <= 1e-12 ||rho||_F^3``).
    """
    if m == 3 and d == 3:
        return _inverse_three(values, jacobian)
    for a in range(m):
        for b in range(a + 1):
            total = 0.0
            for c in range(d):
                total += values[a * d + c] * values[b * d + c]
            gram[a, b] = total
            gram[b, a] = total
            gram[a, m + b] = 1.0 if a == b else 0.0
            gram[b, m + a] = 1.0 if a == b else 0.0
    scale = 0.0
    for a in range(m):
        scale = max(scale, abs(gram[a, a]))
    for col in range(m):
        pivot = col
        for row in range(col + 1, m):
            if abs(gram[row, col]) > abs(gram[pivot, col]):
                pivot = row
        if not abs(gram[pivot, col]) > 1e-14 * scale:
            return False
        if pivot != col:
            for j in range(2 * m):
                held = gram[col, j]
                gram[col, j] = gram[pivot, j]
                gram[pivot, j] = held
        inverse_pivot = 1.0 / gram[col, col]
        for j in range(2 * m):
            gram[col, j] *= inverse_pivot
        for row in range(m):
            if row != col:
                factor = gram[row, col]
                if factor != 0.0:
                    for j in range(2 * m):
                        gram[row, j] -= factor * gram[col, j]
    for c in range(d):
        for j in range(m):
            total = 0.0
            for a in range(m):
                total += values[a * d + c] * gram[a, m + j]
            jacobian[c, j] = total
    return True


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_prior(values, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture, learn,
               log_lambda_max, inv_noise_prior):
    total = 0.0
    for k in range(m):
        quad = 0.0
        for c in range(d):
            diff = values[k * d + c] - mu[k * d + c]
            quad += diff * diff * inv_var[k * d + c]
        if mixture:
            a = log_narrow - 0.5 * quad
            b = log_wide - 0.5 * quad * inv_c2
            top = a if a > b else b
            low = b if a > b else a
            total += top + fast_log(1.0 + exp_nonpositive(low - top))
        else:
            total += -0.5 * quad
    if learn:
        for c in range(d):
            value = values[m * d + c]
            if value < 0.0 or value > log_lambda_max:
                return -np.inf
            total -= value * inv_noise_prior
    return total


@njit(fastmath=_FAST, inline="always", **_JIT)
def _noise_cholesky(values, m, d, learn, var_chi, sigma2, jacobian, root):
    """``root`` (d, d) := the lower Cholesky factor of the particle's noise covariance
    ``S = sigma2 J J^T + diag(lambda_c var_c)``; returns ``log det S`` (``-inf`` if ``S``
    is not positive definite)."""
    for a in range(d):
        for b in range(a + 1):
            total = 0.0
            for j in range(m):
                total += jacobian[a, j] * jacobian[b, j]
            root[a, b] = sigma2 * total
        scale = np.exp(values[m * d + a]) if learn else 1.0
        root[a, a] += scale * var_chi[a]
    log_det = 0.0
    for a in range(d):
        for b in range(a + 1):
            total = root[a, b]
            for q in range(b):
                total -= root[a, q] * root[b, q]
            if a == b:
                if not total > 0.0:
                    return -np.inf
                root[a, a] = np.sqrt(total)
                log_det += 2.0 * np.log(root[a, a])
            else:
                root[a, b] = total / root[b, b]
    return log_det


@njit(fastmath=_FAST, inline="always", **_JIT)
def _whitened_square(root, vector, d):
    """``vector^T S^-1 vector`` with ``root`` the lower Cholesky factor of ``S``."""
    total = 0.0
    for a in range(d):
        value = vector[a]
        for q in range(a):
            value -= root[a, q] * vector[q]
        vector[a] = value / root[a, a]  # forward substitution in place
        total += vector[a] * vector[a]
    return total


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_likelihood_three(values, learn, var_chi, sigma2, jacobian, scc, suc, suu, st):
    """:func:`_log_likelihood` for ``d = m = 3`` and ``sigma2 > 0`` in scalars: ``S = L D
    L^T``, ``tr(S^-1 R) = sum_c (a_c R a_c^T) / D_c`` with ``a_c`` the rows of ``L^-1``."""
    v0, v1, v2 = var_chi[0], var_chi[1], var_chi[2]
    if learn:
        v0 *= np.exp(values[9])
        v1 *= np.exp(values[10])
        v2 *= np.exp(values[11])
    j = jacobian
    s00 = sigma2 * (j[0, 0] * j[0, 0] + j[0, 1] * j[0, 1] + j[0, 2] * j[0, 2]) + v0
    s01 = sigma2 * (j[0, 0] * j[1, 0] + j[0, 1] * j[1, 1] + j[0, 2] * j[1, 2])
    s02 = sigma2 * (j[0, 0] * j[2, 0] + j[0, 1] * j[2, 1] + j[0, 2] * j[2, 2])
    s11 = sigma2 * (j[1, 0] * j[1, 0] + j[1, 1] * j[1, 1] + j[1, 2] * j[1, 2]) + v1
    s12 = sigma2 * (j[1, 0] * j[2, 0] + j[1, 1] * j[2, 1] + j[1, 2] * j[2, 2])
    s22 = sigma2 * (j[2, 0] * j[2, 0] + j[2, 1] * j[2, 1] + j[2, 2] * j[2, 2]) + v2
    d0 = s00
    l10 = s01 / d0
    l20 = s02 / d0
    d1 = s11 - l10 * s01
    l21 = (s12 - l20 * s01) / d1
    d2 = s22 - l20 * s02 - l21 * l21 * d1
    determinant = d0 * d1 * d2
    if not (d0 > 0.0 and d1 > 0.0 and d2 > 0.0 and determinant > 0.0):
        return -np.inf
    # R = scc - J suc - suc^T J^T + J suu J^T; row c of J suu is (J suu)_c.
    r = np.empty((3, 3))
    for a in range(3):
        t0 = j[a, 0] * suu[0, 0] + j[a, 1] * suu[1, 0] + j[a, 2] * suu[2, 0]
        t1 = j[a, 0] * suu[0, 1] + j[a, 1] * suu[1, 1] + j[a, 2] * suu[2, 1]
        t2 = j[a, 0] * suu[0, 2] + j[a, 1] * suu[1, 2] + j[a, 2] * suu[2, 2]
        for b in range(a + 1):
            value = (scc[a, b] - (j[a, 0] * suc[0, b] + j[a, 1] * suc[1, b] + j[a, 2] * suc[2, b])
                     - (j[b, 0] * suc[0, a] + j[b, 1] * suc[1, a] + j[b, 2] * suc[2, a])
                     + t0 * j[b, 0] + t1 * j[b, 1] + t2 * j[b, 2])
            r[a, b] = value
            r[b, a] = value
    # L^-1 = [[1, 0, 0], [-l10, 1, 0], [l10 l21 - l20, -l21, 1]]
    a20 = l10 * l21 - l20
    form1 = r[1, 1] - 2.0 * l10 * r[0, 1] + l10 * l10 * r[0, 0]
    form2 = (a20 * a20 * r[0, 0] + l21 * l21 * r[1, 1] + r[2, 2]
             - 2.0 * a20 * l21 * r[0, 1] + 2.0 * a20 * r[0, 2] - 2.0 * l21 * r[1, 2])
    trace = r[0, 0] / d0 + form1 / d1 + form2 / d2
    if trace < 0.0:
        trace = 0.0
    return -0.5 * trace - 0.5 * st * np.log(determinant)


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_likelihood(values, m, d, learn, var_chi, sigma2, jacobian, work, scc, suc, suu, st):
    """The log likelihood of the statistics under one particle (``work`` a (3, d, d)
    scratch array), up to a constant."""
    if sigma2 == 0.0:  # diagonal S: entry by entry
        total = 0.0
        for c in range(d):
            linear = 0.0
            form = 0.0
            for j in range(m):
                linear += jacobian[c, j] * suc[j, c]
                row = 0.0
                for q in range(m):
                    row += suu[j, q] * jacobian[c, q]
                form += jacobian[c, j] * row
            residual = scc[c, c] - 2.0 * linear + form
            if residual < 0.0:
                residual = 0.0
            if learn:
                log_lambda = values[m * d + c]
                total += (-0.5 * residual / var_chi[c] * np.exp(-log_lambda)
                          - 0.5 * st * log_lambda)
            else:
                total += -0.5 * residual / var_chi[c]
        return total
    root = work[0]
    if d == 3 and m == 3:
        return _log_likelihood_three(values, learn, var_chi, sigma2, jacobian, scc, suc, suu, st)
    log_det = _noise_cholesky(values, m, d, learn, var_chi, sigma2, jacobian, root)
    if log_det == -np.inf:
        return -np.inf
    inverse = work[1]  # L^-1, lower triangular
    for b in range(d):
        for a in range(d):
            if a < b:
                inverse[a, b] = 0.0
                continue
            value = 1.0 if a == b else 0.0
            for q in range(b, a):
                value -= root[a, q] * inverse[q, b]
            inverse[a, b] = value / root[a, a]
    residual = work[2]  # R = sum t r r^T
    for a in range(d):
        for b in range(a + 1):
            value = scc[a, b]
            for j in range(m):
                value -= jacobian[a, j] * suc[j, b] + jacobian[b, j] * suc[j, a]
                row = 0.0
                for q in range(m):
                    row += suu[j, q] * jacobian[b, q]
                value += jacobian[a, j] * row
            residual[a, b] = value
            residual[b, a] = value
    # tr(S^-1 R) = tr(L^-T L^-1 R) = sum_ba (L^-1 R)_ba (L^-1)_ba
    trace = 0.0
    for b in range(d):
        for a in range(b + 1):
            value = 0.0
            for q in range(d):
                value += inverse[b, q] * residual[q, a]
            trace += value * inverse[b, a]
    if trace < 0.0:
        trace = 0.0
    return -0.5 * trace - 0.5 * st * log_det


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_target_one(values, m, d, jacobian, gram, work, mu, inv_var, log_narrow, log_wide,
                    inv_c2, mixture, learn, log_lambda_max, inv_noise_prior, var_chi, sigma2,
                    scc, suc, suu, st):
    prior = _log_prior(values, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture, learn,
                       log_lambda_max, inv_noise_prior)
    if prior == -np.inf:
        return -np.inf
    if not forward_jacobian(values, m, d, jacobian, gram):
        return -np.inf
    return prior + _log_likelihood(values, m, d, learn, var_chi, sigma2, jacobian, work, scc, suc,
                                   suu, st)


@njit(parallel=True, fastmath=_FAST, **_JIT)
def fill_jacobians(x, m, d, jacobians):
    """``jacobians`` (d * m, N): each particle's forward Jacobian ``pinv(rho_i)``, entry
    ``(c, j)`` in row ``c * m + j`` (NaN for a particle whose ``rho`` is singular)."""
    size, n = x.shape
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        values = np.empty(size)
        jacobian = np.empty((d, m))
        gram = np.empty((m, 2 * m))
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            for e in range(size):
                values[e] = x[e, i]
            ok = forward_jacobian(values, m, d, jacobian, gram)
            for c in range(d):
                for j in range(m):
                    jacobians[c * m + j, i] = jacobian[c, j] if ok else np.nan


@njit(fastmath=_FAST, inline="always", **_JIT)
def _increment_three(x, jacobians, learn, var_chi, sigma2, u, chi, out, start, stop):
    """:func:`increment` for ``d = m = 3``, particles ``start:stop``, in scalars that
    vectorise: ``S = L D L^T`` by hand, so ``r^T S^-1 r = sum z_c^2 / D_c`` and ``log det S
    = log(D_0 D_1 D_2)`` (one logarithm, no square root)."""
    for i in range(start, stop):
        j00, j01, j02 = jacobians[0, i], jacobians[1, i], jacobians[2, i]
        j10, j11, j12 = jacobians[3, i], jacobians[4, i], jacobians[5, i]
        j20, j21, j22 = jacobians[6, i], jacobians[7, i], jacobians[8, i]
        v0, v1, v2 = var_chi[0], var_chi[1], var_chi[2]
        if learn:  # lambda_c = exp(log lambda_c), log lambda_c in [0, log 10]
            v0 /= exp_nonpositive(-x[9, i])
            v1 /= exp_nonpositive(-x[10, i])
            v2 /= exp_nonpositive(-x[11, i])
        s00 = sigma2 * (j00 * j00 + j01 * j01 + j02 * j02) + v0
        s01 = sigma2 * (j00 * j10 + j01 * j11 + j02 * j12)
        s02 = sigma2 * (j00 * j20 + j01 * j21 + j02 * j22)
        s11 = sigma2 * (j10 * j10 + j11 * j11 + j12 * j12) + v1
        s12 = sigma2 * (j10 * j20 + j11 * j21 + j12 * j22)
        s22 = sigma2 * (j20 * j20 + j21 * j21 + j22 * j22) + v2
        r0 = chi[0] - (j00 * u[0] + j01 * u[1] + j02 * u[2])
        r1 = chi[1] - (j10 * u[0] + j11 * u[1] + j12 * u[2])
        r2 = chi[2] - (j20 * u[0] + j21 * u[1] + j22 * u[2])
        d0 = s00
        l10 = s01 / d0
        l20 = s02 / d0
        d1 = s11 - l10 * s01
        l21 = (s12 - l20 * s01) / d1
        d2 = s22 - l20 * s02 - l21 * l21 * d1
        z1 = r1 - l10 * r0
        z2 = r2 - l20 * r0 - l21 * z1
        determinant = d0 * d1 * d2
        if d0 > 0.0 and d1 > 0.0 and d2 > 0.0 and determinant > 0.0:
            out[i] = (-0.5 * (r0 * r0 / d0 + z1 * z1 / d1 + z2 * z2 / d2)
                      - 0.5 * fast_log(determinant))
        else:  # a singular particle (NaN Jacobian) or a noise that is not positive definite
            out[i] = -np.inf


@njit(parallel=True, fastmath=_FAST, **_JIT)
def increment(x, jacobians, m, d, learn, var_chi, sigma2, u, chi, out):
    """``out_i`` = the log likelihood of one move ``(u, chi)`` under particle ``i``, from the
    cached forward Jacobians (:func:`fill_jacobians`; ``-inf`` where ``rho`` is singular)."""
    size, n = x.shape
    if sigma2 == 0.0:  # diagonal noise: entry by entry, vectorised over the particles
        for i in range(n):
            out[i] = 0.0
        for c in range(d):
            inverse = 1.0 / var_chi[c]
            for i in range(n):
                residual = chi[c]
                for j in range(m):
                    residual -= jacobians[c * m + j, i] * u[j]
                if learn:
                    log_lambda = x[m * d + c, i]
                    out[i] += (-0.5 * residual * residual * inverse * np.exp(-log_lambda)
                               - 0.5 * log_lambda)
                else:
                    out[i] += -0.5 * residual * residual * inverse
        for i in range(n):
            if np.isnan(out[i]):
                out[i] = -np.inf
        return
    if d == 3 and m == 3:
        for chunk in prange((n + CHUNK - 1) // CHUNK):
            _increment_three(x, jacobians, learn, var_chi, sigma2, u, chi, out,
                             chunk * CHUNK, min(n, (chunk + 1) * CHUNK))
        return
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        values = np.empty(size)
        jacobian = np.empty((d, m))
        root = np.empty((d, d))
        residual = np.empty(d)
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            if np.isnan(jacobians[0, i]):
                out[i] = -np.inf
                continue
            for e in range(size):
                values[e] = x[e, i]
            for c in range(d):
                value = chi[c]
                for j in range(m):
                    jacobian[c, j] = jacobians[c * m + j, i]
                    value -= jacobian[c, j] * u[j]
                residual[c] = value
            log_det = _noise_cholesky(values, m, d, learn, var_chi, sigma2, jacobian, root)
            if log_det == -np.inf:
                out[i] = -np.inf
                continue
            out[i] = -0.5 * _whitened_square(root, residual, d) - 0.5 * log_det


@njit(fastmath=_FAST, **_JIT)
def ess_after(log_weights, inc, delta):
    """The effective sample size of ``log_weights + delta * inc`` (normalised), in [1, N]."""
    n = log_weights.shape[0]
    top = -np.inf
    for i in range(n):
        top = max(top, log_weights[i] + delta * inc[i])
    first = 0.0
    second = 0.0
    for i in range(n):
        w = exp_nonpositive(log_weights[i] + delta * inc[i] - top)
        first += w
        second += w * w
    return first * first / second


@njit(fastmath=_FAST, **_JIT)
def commit(x, log_weights, inc, delta, w, mean, blocks, d):
    """``log_weights += delta * inc`` (shifted so that its largest is 0), ``w`` the
    normalised weights, ``mean`` (D,) the weighted mean, ``blocks`` (m, d, d) the
    weighted covariance of each row of ``rho`` (entries ``k d .. k d + d - 1``).

    The moments are summed about the heaviest particle (a member of the cloud,
    so the centred sums lose little to cancellation). Returns the ESS.
    """
    size, n = x.shape
    m = blocks.shape[0]
    for i in range(n):
        log_weights[i] += delta * inc[i]
    heaviest = np.argmax(log_weights)
    top = log_weights[heaviest]
    total = 0.0
    for i in range(n):
        log_weights[i] -= top
        w[i] = exp_nonpositive(log_weights[i])
        total += w[i]
    squares = 0.0
    scale = 1.0 / total
    for i in range(n):
        w[i] *= scale
        squares += w[i] * w[i]
    centred = np.empty((size, n))
    first = np.empty(size)
    for e in range(size):
        pivot = x[e, heaviest]
        row = x[e]
        out = centred[e]
        acc = 0.0
        for i in range(n):
            out[i] = row[i] - pivot
            acc += w[i] * out[i]
        first[e] = acc
        mean[e] = pivot + acc
    for k in range(m):
        for a in range(d):
            for b in range(a + 1):
                left = centred[k * d + a]
                right = centred[k * d + b]
                acc = 0.0
                for i in range(n):
                    acc += w[i] * left[i] * right[i]
                value = acc - first[k * d + a] * first[k * d + b]
                blocks[k, a, b] = value
                blocks[k, b, a] = value
    return 1.0 / squares


@njit(fastmath=_FAST, **_JIT)
def full_covariance(x, w, mean, cov):
    """The weighted covariance (D, D) of the cloud about ``mean``."""
    size, n = x.shape
    centred = np.empty((size, n))
    for e in range(size):
        for i in range(n):
            centred[e, i] = x[e, i] - mean[e]
    for a in range(size):
        for b in range(a + 1):
            acc = 0.0
            left = centred[a]
            right = centred[b]
            for i in range(n):
                acc += w[i] * left[i] * right[i]
            cov[a, b] = acc
            cov[b, a] = acc


@njit(fastmath=_FAST, **_JIT)
def _predict_three(x, jacobians, w, learn, var_chi, sigma2, u, mean, cov, noise):
    """:func:`predict` for ``d = m = 3`` in one branch-free pass (a singular particle,
    NaN in the cache, counts with weight 0); the moves are summed about the first
    particle's, so the centred second moment loses little to cancellation."""
    n = x.shape[1]
    p0 = p1 = p2 = 0.0
    for i in range(n):  # the pivot: the first particle with a forward Jacobian
        if jacobians[0, i] == jacobians[0, i]:
            p0 = jacobians[0, i] * u[0] + jacobians[1, i] * u[1] + jacobians[2, i] * u[2]
            p1 = jacobians[3, i] * u[0] + jacobians[4, i] * u[1] + jacobians[5, i] * u[2]
            p2 = jacobians[6, i] * u[0] + jacobians[7, i] * u[1] + jacobians[8, i] * u[2]
            break
    total = m0 = m1 = m2 = 0.0
    q00 = q01 = q02 = q11 = q12 = q22 = 0.0
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    v0 = v1 = v2 = 0.0
    for i in range(n):
        ok = jacobians[0, i] == jacobians[0, i]
        weight = w[i] if ok else 0.0
        j00 = jacobians[0, i] if ok else 0.0
        j01 = jacobians[1, i] if ok else 0.0
        j02 = jacobians[2, i] if ok else 0.0
        j10 = jacobians[3, i] if ok else 0.0
        j11 = jacobians[4, i] if ok else 0.0
        j12 = jacobians[5, i] if ok else 0.0
        j20 = jacobians[6, i] if ok else 0.0
        j21 = jacobians[7, i] if ok else 0.0
        j22 = jacobians[8, i] if ok else 0.0
        a0 = j00 * u[0] + j01 * u[1] + j02 * u[2] - p0
        a1 = j10 * u[0] + j11 * u[1] + j12 * u[2] - p1
        a2 = j20 * u[0] + j21 * u[1] + j22 * u[2] - p2
        total += weight
        m0 += weight * a0
        m1 += weight * a1
        m2 += weight * a2
        q00 += weight * a0 * a0
        q01 += weight * a0 * a1
        q02 += weight * a0 * a2
        q11 += weight * a1 * a1
        q12 += weight * a1 * a2
        q22 += weight * a2 * a2
        g00 += weight * (j00 * j00 + j01 * j01 + j02 * j02)
        g01 += weight * (j00 * j10 + j01 * j11 + j02 * j12)
        g02 += weight * (j00 * j20 + j01 * j21 + j02 * j22)
        g11 += weight * (j10 * j10 + j11 * j11 + j12 * j12)
        g12 += weight * (j10 * j20 + j11 * j21 + j12 * j22)
        g22 += weight * (j20 * j20 + j21 * j21 + j22 * j22)
        if learn:  # lambda_c = exp(log lambda_c), log lambda_c in [0, log 10]
            v0 += weight / exp_nonpositive(-x[9, i])
            v1 += weight / exp_nonpositive(-x[10, i])
            v2 += weight / exp_nonpositive(-x[11, i])
        else:
            v0 += weight
            v1 += weight
            v2 += weight
    if not total > 0.0:
        return False
    m0 /= total
    m1 /= total
    m2 /= total
    mean[0], mean[1], mean[2] = p0 + m0, p1 + m1, p2 + m2
    cov[0, 0] = q00 / total - m0 * m0
    cov[0, 1] = cov[1, 0] = q01 / total - m0 * m1
    cov[0, 2] = cov[2, 0] = q02 / total - m0 * m2
    cov[1, 1] = q11 / total - m1 * m1
    cov[1, 2] = cov[2, 1] = q12 / total - m1 * m2
    cov[2, 2] = q22 / total - m2 * m2
    scale = sigma2 / total
    noise[0, 0] = scale * g00 + var_chi[0] * v0 / total
    noise[0, 1] = noise[1, 0] = scale * g01
    noise[0, 2] = noise[2, 0] = scale * g02
    noise[1, 1] = scale * g11 + var_chi[1] * v1 / total
    noise[1, 2] = noise[2, 1] = scale * g12
    noise[2, 2] = scale * g22 + var_chi[2] * v2 / total
    return True


@njit(fastmath=_FAST, **_JIT)
def predict(x, jacobians, w, m, d, learn, var_chi, sigma2, u, mean, cov, noise):
    """The posterior predictive of the POM move of ``u``: ``mean`` (d,) and ``cov``
    (d, d) of ``J_i u`` over the weighted particles (cached Jacobians), and ``noise``
    (d, d) the weighted mean of the particles' noise covariances ``sigma2 J_i J_i^T +
    diag(lambda_c var_c)``."""
    if d == 3 and m == 3:
        return _predict_three(x, jacobians, w, learn, var_chi, sigma2, u, mean, cov, noise)
    n = x.shape[1]
    moves = np.zeros((d, n))
    mean[:] = 0.0
    noise[:, :] = 0.0
    total = 0.0
    for i in range(n):
        if w[i] == 0.0 or np.isnan(jacobians[0, i]):
            continue
        total += w[i]
        for c in range(d):
            move = 0.0
            for j in range(m):
                move += jacobians[c * m + j, i] * u[j]
            moves[c, i] = move
            mean[c] += w[i] * move
            scale = np.exp(x[m * d + c, i]) if learn else 1.0
            noise[c, c] += w[i] * scale * var_chi[c]
            if sigma2 != 0.0:
                for b in range(c + 1):
                    gram = 0.0
                    for j in range(m):
                        gram += jacobians[c * m + j, i] * jacobians[b * m + j, i]
                    noise[c, b] += w[i] * sigma2 * gram
    if total <= 0.0:
        return False
    for c in range(d):
        mean[c] /= total
        for b in range(c + 1):
            noise[c, b] /= total
            noise[b, c] = noise[c, b]
    for a in range(d):
        for b in range(a + 1):
            acc = 0.0
            for i in range(n):
                if w[i] == 0.0 or np.isnan(jacobians[0, i]):
                    continue
                acc += w[i] * (moves[a, i] - mean[a]) * (moves[b, i] - mean[b])
            cov[a, b] = acc / total
            cov[b, a] = acc / total
    return True


@njit(**_JIT)
def systematic(w, u0, ancestors):
    """Systematic resampling: ``ancestors`` of the points ``(j + u0) / N``."""
    n = w.shape[0]
    cumulative = 0.0
    i = 0
    for j in range(n):
        point = (j + u0) / n
        while i < n - 1 and cumulative + w[i] < point:
            cumulative += w[i]
            i += 1
        ancestors[j] = i


@njit(**_JIT)
def gather(x, ancestors, spare):
    """``x[:, j] = x[:, ancestors[j]]`` for every ``j``, through ``spare`` (same shape)."""
    size, n = x.shape
    for e in range(size):
        row = x[e]
        out = spare[e]
        for j in range(n):
            out[j] = row[ancestors[j]]
    x[:, :] = spare


@njit(parallel=True, fastmath=_FAST, **_JIT)
def log_target(x, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture, learn,
               log_lambda_max, inv_noise_prior, var_chi, sigma2, scc, suc, suu, st, out):
    """``out_i`` = log prior + log likelihood (the statistics') of particle ``i``, up to a constant."""
    size, n = x.shape
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        values = np.empty(size)
        jacobian = np.empty((d, m))
        gram = np.empty((m, 2 * m))
        work = np.empty((3, d, d))
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            for e in range(size):
                values[e] = x[e, i]
            out[i] = _log_target_one(values, m, d, jacobian, gram, work, mu, inv_var,
                                     log_narrow, log_wide, inv_c2, mixture, learn,
                                     log_lambda_max, inv_noise_prior, var_chi, sigma2, scc, suc,
                                     suu, st)


@njit(fastmath=_FAST, inline="always", **_JIT)
def _accept(x, logt, accepted, i, proposal, new, log_ratio, uniform):
    """The Metropolis-Hastings decision for particle ``i``: on acceptance ``x[:, i]``
    becomes ``proposal`` and ``logt[i]`` its log target ``new``; returns 1 if accepted."""
    if log_ratio >= 0.0 or uniform < exp_nonpositive(log_ratio):
        for e in range(x.shape[0]):
            x[e, i] = proposal[e]
        logt[i] = new
        accepted[i] = 1
        return 1
    accepted[i] = 0
    return 0


@njit(parallel=True, fastmath=_FAST, **_JIT)
def metropolis(x, logt, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture, learn,
               log_lambda_max, inv_noise_prior, var_chi, sigma2, scc, suc, suu, st, independent,
               centre, root, root_inverse, seed, accepted):
    """One Metropolis-Hastings step of every particle against the statistics' posterior.

    ``independent``: propose ``centre + root z`` (a Gaussian fitted to the
    cloud; ``root_inverse`` the inverse of the lower-triangular ``root``)
    whatever the particle, with the Hastings correction; otherwise a random
    walk ``x + root z``. ``logt`` (the particles' log targets) and ``x`` are
    updated in place; ``accepted_i`` is 1 where the proposal was taken.
    Returns the number accepted.
    """
    size, n = x.shape
    base = hash_seed(seed)
    pairs = (size + 1) // 2
    n_chunks = (n + CHUNK - 1) // CHUNK
    counts = np.zeros(n_chunks, np.int64)
    for chunk in prange(n_chunks):
        z = np.empty(2 * pairs)
        proposal = np.empty(size)
        jacobian = np.empty((d, m))
        gram = np.empty((m, 2 * m))
        work = np.empty((3, d, d))
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            for p in range(pairs):
                a, b = normal_pair(base, np.uint64(p * n + i))
                z[2 * p] = a
                z[2 * p + 1] = b
            for a in range(size):
                step = 0.0
                for b in range(a + 1):
                    step += root[a, b] * z[b]
                proposal[a] = (centre[a] if independent else x[a, i]) + step
            new = _log_target_one(proposal, m, d, jacobian, gram, work, mu, inv_var,
                                  log_narrow, log_wide, inv_c2, mixture, learn, log_lambda_max,
                                  inv_noise_prior, var_chi, sigma2, scc, suc, suu, st)
            if new == -np.inf:
                accepted[i] = 0
                continue
            log_ratio = new - logt[i]
            if independent:
                # log q(current) - log q(proposal); q(proposal) has the whitened z.
                current = 0.0
                fresh = 0.0
                for a in range(size):
                    white = 0.0
                    for b in range(a + 1):
                        white += root_inverse[a, b] * (x[b, i] - centre[b])
                    current += white * white
                    fresh += z[a] * z[a]
                log_ratio += -0.5 * current + 0.5 * fresh
            counts[chunk] += _accept(x, logt, accepted, i, proposal, new, log_ratio,
                                     uniform53(base, np.uint64(pairs * n + i)))
    return counts.sum()



@njit(fastmath=_FAST, **_JIT)
def _forward_moments_three(jacobians, w, mean, second):
    """:func:`forward_moments` for ``d = m = 3`` in one branch-free pass."""
    n = jacobians.shape[1]
    total = 0.0
    sums = np.zeros(9)
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for i in range(n):
        ok = jacobians[0, i] == jacobians[0, i]
        weight = w[i] if ok else 0.0
        j00 = jacobians[0, i] if ok else 0.0
        j01 = jacobians[1, i] if ok else 0.0
        j02 = jacobians[2, i] if ok else 0.0
        j10 = jacobians[3, i] if ok else 0.0
        j11 = jacobians[4, i] if ok else 0.0
        j12 = jacobians[5, i] if ok else 0.0
        j20 = jacobians[6, i] if ok else 0.0
        j21 = jacobians[7, i] if ok else 0.0
        j22 = jacobians[8, i] if ok else 0.0
        total += weight
        g00 += weight * (j00 * j00 + j01 * j01 + j02 * j02)
        g01 += weight * (j00 * j10 + j01 * j11 + j02 * j12)
        g02 += weight * (j00 * j20 + j01 * j21 + j02 * j22)
        g11 += weight * (j10 * j10 + j11 * j11 + j12 * j12)
        g12 += weight * (j10 * j20 + j11 * j21 + j12 * j22)
        g22 += weight * (j20 * j20 + j21 * j21 + j22 * j22)
    if not total > 0.0:
        return False
    for e in range(9):
        acc = 0.0
        row = jacobians[e]
        for i in range(n):
            acc += (w[i] * row[i]) if row[i] == row[i] else 0.0
        sums[e] = acc
    for c in range(3):
        for j in range(3):
            mean[c, j] = sums[c * 3 + j] / total
    second[0, 0] = g00 / total
    second[0, 1] = second[1, 0] = g01 / total
    second[0, 2] = second[2, 0] = g02 / total
    second[1, 1] = g11 / total
    second[1, 2] = second[2, 1] = g12 / total
    second[2, 2] = g22 / total
    return True


@njit(fastmath=_FAST, **_JIT)
def forward_moments(jacobians, w, m, d, mean, second):
    """The weighted mean ``mean`` (d, m) of the particles' cached forward Jacobians
    ``J_i = pinv(rho_i)`` and ``second`` (d, d), the weighted mean of ``J_i J_i^T``
    (particles whose ``rho`` is singular left out); returns False if none is left."""
    if d == 3 and m == 3:
        return _forward_moments_three(jacobians, w, mean, second)
    n = jacobians.shape[1]
    mean[:, :] = 0.0
    second[:, :] = 0.0
    total = 0.0
    for i in range(n):
        if w[i] == 0.0 or np.isnan(jacobians[0, i]):
            continue
        total += w[i]
        for c in range(d):
            for j in range(m):
                mean[c, j] += w[i] * jacobians[c * m + j, i]
            for b in range(c + 1):
                acc = 0.0
                for j in range(m):
                    acc += jacobians[c * m + j, i] * jacobians[b * m + j, i]
                second[c, b] += w[i] * acc
    if total <= 0.0:
        return False
    for c in range(d):
        for j in range(m):
            mean[c, j] /= total
        for b in range(c + 1):
            second[c, b] /= total
            second[b, c] = second[c, b]
    return True


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_abs_det(matrix, work, m):
    """``log |det matrix|`` of an (m, m) matrix by elimination with partial pivoting in
    ``work``; ``-inf`` if singular."""
    for a in range(m):
        for b in range(m):
            work[a, b] = matrix[a, b]
    total = 0.0
    for col in range(m):
        pivot = col
        for row in range(col + 1, m):
            if abs(work[row, col]) > abs(work[pivot, col]):
                pivot = row
        value = work[pivot, col]
        if value == 0.0:
            return -np.inf
        if pivot != col:
            for j in range(m):
                held = work[col, j]
                work[col, j] = work[pivot, j]
                work[pivot, j] = held
        total += np.log(abs(value))
        for row in range(col + 1, m):
            factor = work[row, col] / value
            for j in range(col, m):
                work[row, j] -= factor * work[col, j]
    return total


@njit(fastmath=_FAST, inline="always", **_JIT)
def _forward_proposal_density(jacobian, values, m, d, centre, suu, root, scratch, square):
    """``log q(rho)`` of the data-driven proposal up to a constant that depends on the noise
    scales alone: the matrix Gaussian of the forward Jacobian ``J = pinv(rho)`` about
    ``centre``, row covariance ``root root^T`` and column precision ``suu``, times the
    change of variables ``|det dJ/drho| = det(rho rho^T)^(-d)`` (``|det rho|^(-2m)`` for a
    square ``rho``; the derivation is :func:`metropolis_forward`'s). ``scratch`` (d, m) and
    ``square`` (m, d) are workspace."""
    for j in range(m):  # scratch = root^-1 (J - centre), column by column
        for c in range(d):
            value = jacobian[c, j] - centre[c, j]
            for q in range(c):
                value -= root[c, q] * scratch[q, j]
            scratch[c, j] = value / root[c, c]
    form = 0.0
    for c in range(d):
        for j in range(m):
            row = 0.0
            for q in range(m):
                row += suu[j, q] * scratch[c, q]
            form += scratch[c, j] * row
    if m == d:
        for a in range(m):
            for b in range(d):
                square[a, b] = values[a * d + b]
        return -0.5 * form - 2.0 * m * _log_abs_det(square, square, m)
    for a in range(m):  # square[:, :m] = rho rho^T
        for b in range(m):
            total = 0.0
            for c in range(d):
                total += values[a * d + c] * values[b * d + c]
            square[a, b] = total
    return -0.5 * form - d * _log_abs_det(square, square, m)


@njit(parallel=True, fastmath=_FAST, **_JIT)
def metropolis_forward(x, logt, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture, learn,
                       log_lambda_max, inv_noise_prior, var_chi, sigma2, scc, suc, suu, st,
                       centre, root, partial, keep, seed, accepted):
    """One data-driven Metropolis-Hastings step of every particle (``m <= d``).

    The proposal draws the forward Jacobian from the (tempered) likelihood's
    Gaussian about the least-squares ``J`` (``centre``, d x m): ``J' = centre +
    L Z root^T`` with ``Z`` standard normal (d x m), ``root root^T = suu^-1``
    and ``L L^T = sigma2 centre centre^T + diag(lambda_c var_c)``, the noise
    covariance at ``centre`` with the particle's own noise scales (which this
    step keeps); it proposes ``rho' = pinv(J')`` (``J'^-1`` for ``d = m``),
    and the Hastings ratio carries the change of variables. Where the
    likelihood rules, it accepts most proposals whatever the shape of the
    posterior in ``rho``. Returns the number accepted.

    The change of variables. ``pinv`` maps the full-rank ``(m, d)`` matrices
    one to one onto the full-rank ``(d, m)`` ones (``pinv(pinv(A)) = A``), so
    the proposal's density in ``rho`` is the Gaussian's in ``J = pinv(rho)``
    times ``|det dJ/drho|``. For a full-row-rank ``rho`` (``rho pinv(rho) =
    I``) the differential of the pseudo-inverse is ``dJ = -J drho J + (I - J
    rho) drho^T (rho rho^T)^-1``. Rotations on either side (``rho -> U rho
    V^T``, ``J -> V J U^T``) have unit Jacobians, so take ``rho = [Sigma 0]``
    (its singular values): ``J = [Sigma^-1; 0]``, and with ``drho = [dA dB]``
    (``dA`` m x m, ``dB`` m x (d - m)) ``dJ = [-Sigma^-1 dA Sigma^-1; dB^T
    Sigma^-2]``. Entry ``(a, b)`` of ``dA`` is scaled by ``1 / (s_a s_b)``,
    entry ``(a, e)`` of ``dB`` by ``1 / s_a^2``, so ``|det dJ/drho| = prod_a
    s_a^(-2m) * prod_a s_a^(-2(d - m)) = det(rho rho^T)^(-d)``, which is
    ``|det rho|^(-2m)`` for a square ``rho``
    (``test_the_pseudo_inverse_change_of_variables`` checks it against finite
    differences).

    ``partial`` (``keep`` (m, m) then): before ``m`` independent moves ``suu``
    is singular and the likelihood fixes ``J`` only on the motor moves seen,
    ``P = suu suu^+``. The step then keeps the particle's ``J (I - P)``
    (``keep = I - P``) and draws ``J P`` alone: ``J' = J keep + centre + L Z
    root^T`` with ``root root^T = suu^+`` (``root`` (m, m) full, not
    triangular) and ``centre = suc^T suu^+``. The proposal moves along the
    affine slice ``J (I - P) = const`` of ``J``, on which it is the Gaussian
    whose density :func:`_forward_proposal_density` gives (its form sees ``J``
    through ``J P`` alone), and the reverse move lies on the same slice: the
    Hastings ratio is the full step's.
    """
    size, n = x.shape
    base = hash_seed(seed)
    count_z = d * m
    pairs = (count_z + 1) // 2
    n_chunks = (n + CHUNK - 1) // CHUNK
    counts = np.zeros(n_chunks, np.int64)
    for chunk in prange(n_chunks):
        z = np.empty(2 * pairs)
        proposal = np.empty(size)
        jacobian = np.empty((d, m))
        fresh = np.empty((d, m))
        gram = np.empty((m, 2 * m))
        work = np.empty((3, d, d))
        noise_root = np.empty((d, d))
        scratch = np.empty((d, m))
        square = np.empty((m, d))
        values = np.empty(m * d)
        inverse_t = np.empty((d, m))
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            for e in range(size):
                proposal[e] = x[e, i]
            if not forward_jacobian(proposal, m, d, jacobian, gram):
                accepted[i] = 0
                continue
            if _noise_cholesky(proposal, m, d, learn, var_chi, sigma2, centre,
                               noise_root) == -np.inf:
                accepted[i] = 0
                continue
            current_q = _forward_proposal_density(jacobian, proposal, m, d, centre, suu,
                                                  noise_root, scratch, square)
            for p in range(pairs):
                a, b = normal_pair(base, np.uint64(p * n + i))
                z[2 * p] = a
                z[2 * p + 1] = b
            for c in range(d):  # scratch = Z root^T
                for j in range(m):
                    step = 0.0
                    for q in range(m if partial else j + 1):
                        step += root[j, q] * z[c * m + q]
                    scratch[c, j] = step
            for c in range(d):  # J' = centre + L (Z root^T)
                for j in range(m):
                    step = 0.0
                    for q in range(c + 1):
                        step += noise_root[c, q] * scratch[q, j]
                    fresh[c, j] = centre[c, j] + step
            if partial:  # J' += J (I - P): the part no move has seen is kept
                for c in range(d):
                    for j in range(m):
                        kept = 0.0
                        for q in range(m):
                            kept += jacobian[c, q] * keep[q, j]
                        fresh[c, j] += kept
            # rho' = pinv(J'): J'^T read as a particle has the forward Jacobian
            # pinv(J'^T) = pinv(J')^T (inv(J')^T for a square J').
            for j in range(m):
                for c in range(d):
                    values[j * d + c] = fresh[c, j]
            if not forward_jacobian(values, m, d, inverse_t, gram):
                accepted[i] = 0
                continue
            # inverse_t = pinv(J'^T) (d, m) = pinv(J')^T: rho'[k, c] = inverse_t[c, k].
            for k in range(m):
                for c in range(d):
                    proposal[k * d + c] = inverse_t[c, k]
            new = _log_target_one(proposal, m, d, jacobian, gram, work, mu, inv_var,
                                  log_narrow, log_wide, inv_c2, mixture, learn, log_lambda_max,
                                  inv_noise_prior, var_chi, sigma2, scc, suc, suu, st)
            if new == -np.inf:
                accepted[i] = 0
                continue
            proposed_q = _forward_proposal_density(fresh, proposal, m, d, centre, suu,
                                                   noise_root, scratch, square)
            log_ratio = new - logt[i] - proposed_q + current_q
            counts[chunk] += _accept(x, logt, accepted, i, proposal, new, log_ratio,
                                     uniform53(base, np.uint64(pairs * n + i)))
    return counts.sum()


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_det_gram(values, m, d, square):
    """``log det(rho rho^T)`` of the particle ``values`` (``square`` (m, d) workspace)."""
    for a in range(m):
        for b in range(m):
            total = 0.0
            for c in range(d):
                total += values[a * d + c] * values[b * d + c]
            square[a, b] = total
    return _log_abs_det(square, square, m)


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_gaussian(point, centre, root_inverse, log_det_root, size):
    """``log N(point; centre, root root^T)`` but ``-size/2 log(2 pi)``, ``root_inverse``
    lower triangular."""
    total = 0.0
    for a in range(size):
        white = 0.0
        for b in range(a + 1):
            white += root_inverse[a, b] * (point[b] - centre[b])
        total += white * white
    return -0.5 * total - log_det_root


@njit(parallel=True, fastmath=_FAST, **_JIT)
def metropolis_mixture(x, logt, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture, learn,
                       log_lambda_max, inv_noise_prior, var_chi, sigma2, scc, suc, suu, st,
                       defensive_fraction, defensive_scale, prior_constant, centre, root,
                       root_inverse, forward_centres, forward_roots, forward_root_inverses, seed,
                       accepted):
    """One independence Metropolis-Hastings step of every particle (``d > m``) whose
    proposal is an even mixture of the prior itself, a Gaussian in ``x = (rho, log
    lambda)`` (``centre``, ``root``) and ``K`` Gaussians in ``y = (J, log lambda)``, ``J =
    pinv(rho)`` (entry ``(c, j)`` at ``c * m + j``; ``forward_centres`` (K, D),
    ``forward_roots`` (K, D, D)), mapped back by ``rho = pinv(J)``.

    The density in ``x`` of a Gaussian in ``y`` is its density in ``y`` times ``|det
    dJ/drho| = det(rho rho^T)^(-d)`` (:func:`metropolis_forward`), so the proposal's
    density is ``q(x) = (p(x) + N_x(x) + sum_k N_k(y(x)) det(rho rho^T)^(-d)) / (K + 2)``
    (``p`` the prior, normalised: ``prior_constant`` is what :func:`_log_prior` leaves
    out) and the Hastings ratio is ``pi(x') q(x) / (pi(x) q(x'))``. The filter passes
    the prior, the cloud's Gaussian in ``x``, the cloud's Gaussian in ``y`` and the
    Laplace approximation of the target in ``y``. Which fits is the posterior's affair:
    the prior while it rules (a defensive mixture in ``rho``, an exponential in ``log
    lambda``: no Gaussian fits it in 24 dimensions), the Gaussians once the moves do
    (each move's constraints are linear in ``J`` and, for ``d > m``, half of them curved
    in ``rho``: ``chi`` in the row space of ``rho``), the Laplace approximation where the
    cloud has not yet found the posterior. A mixture accepts where one of its components
    fits, and the cloud's own components keep ``q`` from vanishing where the particles
    are (an independence proposal alone is stuck wherever its density is far below the
    target's). Returns the number accepted.
    """
    size, n = x.shape
    count = d * m
    components = forward_centres.shape[0] + 2
    base = hash_seed(seed)
    pairs = (size + 1) // 2
    n_chunks = (n + CHUNK - 1) // CHUNK
    counts = np.zeros(n_chunks, np.int64)
    log_det_x = 0.0
    for a in range(size):
        log_det_x += np.log(abs(root[a, a]))
    log_det_y = np.zeros(components - 2)
    for k in range(components - 2):
        for a in range(size):
            log_det_y[k] += np.log(abs(forward_roots[k, a, a]))
    gaussian_constant = -0.5 * size * np.log(2.0 * np.pi)
    top = 1.0 - np.exp(-log_lambda_max * inv_noise_prior)  # the exponential's mass kept
    for chunk in prange(n_chunks):
        z = np.empty(2 * pairs)
        current_y = np.empty(size)
        fresh_y = np.empty(size)
        proposal = np.empty(size)
        values = np.empty(size)
        jacobian = np.empty((d, m))
        inverse_t = np.empty((d, m))
        gram = np.empty((m, 2 * m))
        work = np.empty((3, d, d))
        square = np.empty((m, d))
        transposed = np.empty(count)
        terms = np.empty(components)
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            for e in range(size):
                values[e] = x[e, i]
            if not forward_jacobian(values, m, d, jacobian, gram):
                accepted[i] = 0
                continue
            for c in range(d):
                for j in range(m):
                    current_y[c * m + j] = jacobian[c, j]
            for e in range(count, size):
                current_y[e] = values[e]
            for p in range(pairs):
                a, b = normal_pair(base, np.uint64(p * n + i))
                z[2 * p] = a
                z[2 * p + 1] = b
            pick = min(int(uniform53(base, np.uint64((pairs + 1) * n + i)) * components),
                       components - 1)
            if pick == 0:  # the prior: each row narrow or wide, each log lambda
                for k in range(m):
                    wide = uniform53(base, np.uint64((pairs + 2 + k) * n + i)) < defensive_fraction
                    spread = defensive_scale if wide else 1.0
                    for c in range(d):
                        proposal[k * d + c] = (mu[k * d + c] + spread * z[k * d + c]
                                               / np.sqrt(inv_var[k * d + c]))
                for c in range(count, size):
                    draw = uniform53(base, np.uint64((pairs + 2 + m + c - count) * n + i))
                    proposal[c] = -np.log1p(-draw * top) / inv_noise_prior
            elif pick == 1:
                for a in range(size):
                    step = 0.0
                    for b in range(a + 1):
                        step += root[a, b] * z[b]
                    proposal[a] = centre[a] + step
            else:
                for a in range(size):
                    step = 0.0
                    for b in range(a + 1):
                        step += forward_roots[pick - 2, a, b] * z[b]
                    fresh_y[a] = forward_centres[pick - 2, a] + step
                # rho' = pinv(J'): J'^T read as a particle has the forward Jacobian pinv(J')^T.
                for c in range(d):
                    for j in range(m):
                        transposed[j * d + c] = fresh_y[c * m + j]
                if not forward_jacobian(transposed, m, d, inverse_t, gram):
                    accepted[i] = 0
                    continue
                for k in range(m):
                    for c in range(d):
                        proposal[k * d + c] = inverse_t[c, k]
                for e in range(count, size):
                    proposal[e] = fresh_y[e]
            if pick < 2:
                if not forward_jacobian(proposal, m, d, inverse_t, gram):
                    accepted[i] = 0
                    continue
                for c in range(d):
                    for j in range(m):
                        fresh_y[c * m + j] = inverse_t[c, j]
                for e in range(count, size):
                    fresh_y[e] = proposal[e]
            new = _log_target_one(proposal, m, d, jacobian, gram, work, mu, inv_var,
                                  log_narrow, log_wide, inv_c2, mixture, learn, log_lambda_max,
                                  inv_noise_prior, var_chi, sigma2, scc, suc, suu, st)
            if new == -np.inf:
                accepted[i] = 0
                continue
            behind = _log_mixture_proposal(
                values, current_y, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture,
                learn, log_lambda_max, inv_noise_prior, prior_constant, gaussian_constant,
                centre, root_inverse, log_det_x, forward_centres, forward_root_inverses,
                log_det_y, square, size, terms)
            ahead = _log_mixture_proposal(
                proposal, fresh_y, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture,
                learn, log_lambda_max, inv_noise_prior, prior_constant, gaussian_constant,
                centre, root_inverse, log_det_x, forward_centres, forward_root_inverses,
                log_det_y, square, size, terms)
            log_ratio = new - logt[i] + behind - ahead
            counts[chunk] += _accept(x, logt, accepted, i, proposal, new, log_ratio,
                                     uniform53(base, np.uint64(pairs * n + i)))
    return counts.sum()


@njit(fastmath=_FAST, inline="always", **_JIT)
def _log_mixture_proposal(values, y, m, d, mu, inv_var, log_narrow, log_wide, inv_c2, mixture,
                          learn, log_lambda_max, inv_noise_prior, prior_constant,
                          gaussian_constant, centre, root_inverse, log_det_x, forward_centres,
                          forward_root_inverses, log_det_y, square, size, terms):
    """``log q(x)`` of :func:`metropolis_mixture`'s proposal (up to ``log (K + 2)``) at
    the particle ``values`` whose ``(J, log lambda)`` is ``y`` (``terms`` (K + 2,)
    workspace)."""
    terms[0] = prior_constant + _log_prior(values, m, d, mu, inv_var, log_narrow, log_wide,
                                           inv_c2, mixture, learn, log_lambda_max,
                                           inv_noise_prior)
    terms[1] = gaussian_constant + _log_gaussian(values, centre, root_inverse, log_det_x, size)
    jacobian_term = d * _log_det_gram(values, m, d, square)
    for k in range(forward_centres.shape[0]):
        terms[k + 2] = (gaussian_constant - jacobian_term
                        + _log_gaussian(y, forward_centres[k], forward_root_inverses[k],
                                        log_det_y[k], size))
    top = terms.max()
    total = 0.0
    for k in range(terms.shape[0]):
        total += exp_nonpositive(terms[k] - top)
    return top + np.log(total)
