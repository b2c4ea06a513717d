"""Numba kernels behind ``InverseJacobianParticleFilter(backend="numba")``.

Private: use :class:`ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`.
The functions are importable for the tests.

One filter update is three parallel passes over the particles and one small
serial step:

1. :func:`weigh` (parallel over fixed chunks of :data:`CHUNK` particles):
   predict ``u_pred_i = rho_i @ chi_delta``, the log likelihood ``l_i``, the
   chunk's maximum ``M_c``, the local weights ``exp(l_i - M_c)``, their running
   sum inside the chunk (the chunk-local CDF), and the chunk's float64 sums
   of ``w``, ``w^2``, ``w |u - u_pred|``, ``w (u - u_pred)`` and its square
   per motor, ``w (rho - K_c)`` and ``w (rho - K_c)^2`` about the chunk's
   heaviest particle ``K_c``, which keeps the one-pass variance accurate
   however narrow the cloud. Weights below ``exp(-300)`` of the chunk's
   largest are set to zero (:func:`exp_nonpositive`).
2. :func:`combine` (serial, O(chunks * m * d)): the log-sum-exp rescaling of
   the chunks, the global CDF offsets, the weighted mean and per-entry std
   (the chunks' centred moments merged exactly), the effective sample size
   and the spread of the predicted moves.
3. :func:`points_below_rows` (parallel over chunks of particles): the
   inverse CDF turned around, how many of the sorted resampling points lie
   at or below each particle's global CDF (one look at its own stratum).
4. :func:`resample_move` (parallel over chunks of output particles): the
   ancestors from those counts (:func:`_ancestors_from_points_below`: a
   histogram and its running sum, where a merge walk would mispredict a
   branch on most outputs) and the move ``rho_new_j = a rho_{a_j} + (1 - a)
   mean + s * z_j`` in one pass.

The per-motor weighting (``weigh_rows``, ``combine_rows``,
``resample_move_rows``, below) runs the same passes with one set of weights
per motor.

Determinism: chunks have a fixed size and the partial sums are combined in
chunk order, and every random number is a pure function of (seed, output
particle index, entry), so the result does not depend on the number of
threads.

Random numbers come from a counter-based generator: the splitmix64 finaliser
of ``base + counter * 0x9E3779B97F4A7C15`` (``base`` is itself a hashed
per-update seed drawn from the filter's ``numpy.random.Generator``). Each
64-bit hash gives one standard normal pair by Box--Muller: 24 bits for the
radius uniform ``(k + 1/2) 2^-24``, 2 bits for the quadrant and 24 bits for
the angle within it; the logarithm, sine and cosine are branch-free float32
polynomials (relative error below 1e-6), so the loop vectorises. The normals
therefore have float32 resolution and are truncated at
``sqrt(2 * 25 * ln 2) = 5.89`` standard deviations (probability 4e-9), which
does not matter for a jitter. Stratified uniforms use a 53-bit hash of the
output index under a second key.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

CHUNK = 512
"""Particles per parallel work item (fixed, so results do not depend on threads)."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)

_JIT = {"cache": True, "error_model": "numpy"}


@njit(**_JIT)
def mix64(z):
    """The splitmix64 finaliser: a bijective 64-bit hash."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@njit(**_JIT)
def normal_pair(base, counter):
    """Two independent standard normals (float32) for one counter value."""
    f32 = np.float32
    z = mix64(base + counter * _GOLDEN)
    # Radius: u1 = (k + 1/2) 2^-24 in (0, 1); ln(u1) from exponent + mantissa.
    k = np.int32(np.int64(z >> np.uint64(40)))
    u1 = (f32(k) + f32(0.5)) * f32(5.9604645e-08)
    bits = np.float32(u1).view(np.int32)
    exponent = f32((bits >> np.int32(23)) - np.int32(127))
    mantissa = np.int32((bits & np.int32(0x007FFFFF)) | np.int32(0x3F800000)).view(np.float32)
    big = f32(mantissa > f32(1.4142135))
    mantissa = mantissa * (f32(1.0) - f32(0.5) * big)
    exponent = exponent + big
    s = (mantissa - f32(1.0)) / (mantissa + f32(1.0))
    s2 = s * s
    log_mantissa = (
        f32(2.0)
        * s
        * (f32(1.0) + s2 * (f32(1.0 / 3.0) + s2 * (f32(0.2) + s2 * (f32(1.0 / 7.0) + s2 * f32(1.0 / 9.0)))))
    )
    radius = np.sqrt(f32(-2.0) * (exponent * f32(0.6931472) + log_mantissa))
    # Angle: a quadrant q and an angle a in [-pi/4, pi/4) inside it.
    quadrant = np.int32(np.int64((z >> np.uint64(38)) & np.uint64(3)))
    angle = (
        f32(np.int32(np.int64((z >> np.uint64(14)) & np.uint64(0xFFFFFF)))) * f32(5.9604645e-08)
        - f32(0.5)
    ) * f32(1.5707964)
    a2 = angle * angle
    sine = angle * (f32(1.0) + a2 * (f32(-1.0 / 6.0) + a2 * (f32(1.0 / 120.0) + a2 * f32(-1.0 / 5040.0))))
    cosine = f32(1.0) + a2 * (
        f32(-0.5) + a2 * (f32(1.0 / 24.0) + a2 * (f32(-1.0 / 720.0) + a2 * f32(1.0 / 40320.0)))
    )
    # Rotate by q * pi/2: (c, s), (-s, c), (-c, -s), (s, -c).
    odd = f32(quadrant & np.int32(1))
    x = odd * sine + (f32(1.0) - odd) * cosine
    y = odd * cosine + (f32(1.0) - odd) * sine
    sign_x = f32(1.0) - f32(2.0) * f32(((quadrant + np.int32(1)) >> np.int32(1)) & np.int32(1))
    sign_y = f32(1.0) - f32(2.0) * f32(quadrant >> np.int32(1))
    return radius * x * sign_x, radius * y * sign_y


@njit(**_JIT)
def uniform53(base, counter):
    """A float64 uniform in [0, 1) for one counter value."""
    z = mix64(base + counter * _GOLDEN)
    return np.float64(np.int64(z >> np.uint64(11))) * 1.1102230246251565e-16


@njit(**_JIT)
def hash_seed(seed):
    """Hash a user seed (int64) into a stream key."""
    return mix64(np.uint64(seed) ^ np.uint64(0x5851F42D4C957F2D))


@njit(parallel=True, **_JIT)
def fill_normals(seed, out):
    """Fill the (N, width) array ``out`` with the jitter normals.

    Entry ``(j, e)`` gets exactly the normal that :func:`resample_move` adds
    (times the std) to entry ``e`` of output particle ``j`` of an N-particle
    cloud: pair ``p = e // 2`` of particle ``j`` is counter ``p * N + j``
    (equal to the last bit of a float32 or one unit in it: the loops are
    vectorised differently). For the tests.
    """
    n, width = out.shape
    pairs = (width + 1) // 2
    base = hash_seed(seed)
    for j in prange(n):
        for p in range(pairs):
            x, y = normal_pair(base, np.uint64(p * n + j))
            out[j, 2 * p] = x
            if 2 * p + 1 < width:
                out[j, 2 * p + 1] = y


@njit(**_JIT)
def stratified_uniforms(seed, n, row=0):
    """The sorted uniforms ``(j + U_j) / n`` that :func:`resample_move` uses.

    ``row`` k gives those of motor k in :func:`resample_move_rows` (counter
    ``k * n + j``).
    """
    base = hash_seed(seed)
    out = np.empty(n, np.float64)
    for j in range(n):
        out[j] = min((j + uniform53(base, np.uint64(row * n + j))) / n, 1.0 - 2.0**-53)
    return out


@njit(fastmath=True, inline="always", **_JIT)
def exp_nonpositive(x):
    """``exp(x)`` for ``-300 <= x <= 0`` (relative error < 1e-13), 0 below -300.

    A vectorisable replacement for the libm call: ``x = n ln 2 + r``, a
    degree-11 Taylor polynomial in ``r`` and ``2^n`` built from its bits.
    Relative weights below ``exp(-300)`` (about 5e-131) become exactly zero,
    so that no weight, nor its square, is a subnormal number (arithmetic on
    subnormals is some hundred times slower).
    """
    if x < -300.0:
        return 0.0
    n = np.floor(x * 1.4426950408889634 + 0.5)
    r = x - n * 0.6931471805598903 - n * 5.497923018708371e-14
    p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6 + r * (1.0 / 24 + r * (1.0 / 120 + r * (
        1.0 / 720 + r * (1.0 / 5040 + r * (1.0 / 40320 + r * (1.0 / 362880 + r * (
            1.0 / 3628800 + r * (1.0 / 39916800)))))))))))
    return p * np.int64((np.int64(n) + 1023) << 52).view(np.float64)


@njit(fastmath=True, **_JIT)
def noise_factor(particles, k, start, stop, noise_ratio, factor):
    """``factor_i = 1 + sum_c noise_ratio_c rho_{k,i,c}^2`` for the particles
    ``start:stop`` of motor ``k``'s row: the POM noise's variance through the
    particle, over ``sigma^2``, plus one (see :func:`weigh`)."""
    d = noise_ratio.shape[0]
    factor[:] = 1.0
    for col in range(d):
        row = particles[k * d + col, start:stop]
        ratio = noise_ratio[col]
        for i in range(stop - start):
            x = np.float64(row[i])
            factor[i] += ratio * x * x


@njit(parallel=True, fastmath=True, **_JIT)
def weigh(particles, u, chi, log_scale, squared, noise_ratio, loglik, wloc, cdfloc, chunk_max,
          chunk_sums, chunk_moments):
    """Pass 1 over the particles; see the module docstring.

    ``particles`` is the entry-major (m*d, N) cloud: row ``k * d + c`` holds
    entry ``(k, c)`` of every particle, so every inner loop runs over
    particles contiguously and vectorises. ``log_scale`` is ``-1 / (2 sigma^2)``; ``squared`` picks the squared norm
    (Gaussian) or the norm (the paper's Eq. 8). ``noise_ratio`` (d,) is
    ``(chi_noise / sigma)^2`` per entry of ``chi``: where any is non-zero
    (Gaussian only) each motor's squared error is divided by
    ``f_k = 1 + sum_c noise_ratio_c rho_kc^2`` and ``-log(f_k) / 2`` is added,
    the POM noise propagated through the particle. Writes ``loglik`` (N,),
    ``wloc`` (N,) the weights ``exp(l_i - M_c)`` (it holds the prediction
    errors in between), ``cdfloc`` (N,), ``chunk_max`` (C,), ``chunk_sums``
    (C, 3 + 2m) holding sum w, sum w^2, sum w |u - u_pred|, then for each
    motor k sum w e_k and sum w e_k^2 with ``e = u - u_pred``, and
    ``chunk_moments`` (C, 3, m*d) holding sum w (rho - K_c),
    sum w (rho - K_c)^2 and the shift K_c: the chunk's heaviest particle,
    which keeps the one-pass variance accurate however narrow the cloud.
    """
    md, n = particles.shape
    m = u.shape[0]
    d = chi.shape[0]
    n_chunks = chunk_max.shape[0]
    for c in prange(n_chunks):
        start = c * CHUNK
        stop = min(n, start + CHUNK)
        size = stop - start
        # Loops run from 0 over slices: LLVM then knows no index is negative
        # and vectorises (with range(start, stop) it does not).
        lik = loglik[start:stop]
        weight = wloc[start:stop]
        cdf = cdfloc[start:stop]
        r2 = np.zeros(size)
        err = np.empty((m, size))
        propagate = squared and np.any(noise_ratio > 0.0)
        extra = size if propagate else 0  # the noise's buffers, only when it is on
        scaled = np.zeros(extra)
        log_factor = np.zeros(extra)
        factor = np.empty(extra)
        for k in range(m):
            acc = err[k]
            acc[:] = u[k]
            for col in range(d):
                row = particles[k * d + col, start:stop]
                x = chi[col]
                for i in range(size):
                    acc[i] -= np.float64(row[i]) * x
            for i in range(size):
                r2[i] += acc[i] * acc[i]
            if propagate:
                noise_factor(particles, k, start, stop, noise_ratio, factor)
                for i in range(size):
                    scaled[i] += acc[i] * acc[i] / factor[i]
                    log_factor[i] += np.log(factor[i])
        top = -np.inf
        heaviest = 0
        for i in range(size):
            r = np.sqrt(r2[i])
            if propagate:
                value = log_scale * scaled[i] - 0.5 * log_factor[i]
            else:
                value = log_scale * (r2[i] if squared else r)
            lik[i] = value
            weight[i] = r
            if value > top:
                top = value
                heaviest = i
        chunk_max[c] = top
        s_w2 = 0.0
        s_err = 0.0
        for i in range(size):
            w = exp_nonpositive(lik[i] - top)
            s_err += w * weight[i]
            weight[i] = w
            s_w2 += w * w
        s_w = 0.0
        for i in range(size):
            s_w += weight[i]
            cdf[i] = s_w
        chunk_sums[c, 0] = s_w
        chunk_sums[c, 1] = s_w2
        chunk_sums[c, 2] = s_err
        for k in range(m):
            acc = err[k]
            sum1 = 0.0
            sum2 = 0.0
            for i in range(size):
                wd = weight[i] * acc[i]
                sum1 += wd
                sum2 += wd * acc[i]
            chunk_sums[c, 3 + 2 * k] = sum1
            chunk_sums[c, 4 + 2 * k] = sum2
        for e in range(md):
            row = particles[e, start:stop]
            sum1 = 0.0
            sum2 = 0.0
            k = np.float64(row[heaviest])
            for i in range(size):
                delta = np.float64(row[i]) - k
                wd = weight[i] * delta
                sum1 += wd
                sum2 += wd * delta
            chunk_moments[c, 0, e] = sum1
            chunk_moments[c, 1, e] = sum2
            chunk_moments[c, 2, e] = k


@njit(**_JIT)
def combine(chunk_max, chunk_sums, chunk_moments, factor, offset, mean, std):
    """Serial step: rescale the chunks to the global maximum and reduce them.

    ``mean`` and ``std`` are flat (m*d,) float64. Writes ``factor`` (C,) =
    exp(M_c - M), ``offset`` (C,) the global CDF before each chunk, ``mean``
    and ``std`` (weighted; the chunks' centred moments are merged exactly, as
    in Chan et al.'s parallel variance), and returns ``(total,
    log_normaliser, ess, mean_error, prediction_std)``: the unnormalised total
    weight, ``M + log(total)``, the effective sample size, the weighted mean
    prediction error and ``sqrt(sum_k Var_w(u_pred_k))``, the weighted spread
    of the particles' predicted moves.
    """
    n_chunks = chunk_max.shape[0]
    md = chunk_moments.shape[2]
    n_pred = chunk_sums.shape[1] - 3
    top = chunk_max.max()
    total = 0.0
    total2 = 0.0
    err = 0.0
    pred = np.zeros(n_pred)
    for c in range(n_chunks):
        f = np.exp(chunk_max[c] - top)
        factor[c] = f
        offset[c] = total
        total += f * chunk_sums[c, 0]
        total2 += f * f * chunk_sums[c, 1]
        err += f * chunk_sums[c, 2]
        for k in range(n_pred):
            pred[k] += f * chunk_sums[c, 3 + k]
    for e in range(md):
        # Weighted mean of the chunk means, then the merged centred moment.
        acc = 0.0
        for c in range(n_chunks):
            weight = factor[c] * chunk_sums[c, 0]
            if weight > 0.0:
                acc += weight * (chunk_moments[c, 2, e] + chunk_moments[c, 0, e] / chunk_sums[c, 0])
        centre = acc / total
        m2 = 0.0
        for c in range(n_chunks):
            weight_c = chunk_sums[c, 0]
            if factor[c] * weight_c > 0.0:
                offset_c = chunk_moments[c, 0, e] / weight_c
                within = chunk_moments[c, 1, e] - weight_c * offset_c * offset_c
                between = chunk_moments[c, 2, e] + offset_c - centre
                m2 += factor[c] * (max(within, 0.0) + weight_c * between * between)
        mean[e] = centre
        std[e] = np.sqrt(m2 / total)
    variance = 0.0
    for k in range(n_pred // 2):
        first = pred[2 * k] / total
        variance += max(pred[2 * k + 1] / total - first * first, 0.0)
    ess = total * total / total2
    return total, top + np.log(total), ess, err / total, np.sqrt(variance)


@njit(parallel=True, fastmath=True, **_JIT)
def resample_move(particles, out, below, mode, ancestors, seed_normals, shrink, mean, jitter_std):
    """Pass 2: ancestors by inverse CDF, then ``out_j = particles_{a_j} + s * z_j``.

    ``particles`` and ``out`` are entry-major (m*d, N). In modes 0
    (stratified) and 1 (systematic) the ancestors come from ``below``
    (1, N), the points below each particle's CDF (:func:`points_below_rows`
    with the one row of the joint weights), and are written into
    ``ancestors`` (N,); in mode 2 they are read from it. The move is ``out_j
    = a rho_{a_j} + (1 - a) mean + s z_j`` with ``a`` = ``shrink`` (1 for
    the paper's jitter), ``mean`` and ``jitter_std`` ``s`` flat (m*d,)
    float64; the normals come from ``seed_normals`` keyed by output index and
    entry (see :func:`fill_normals`).
    """
    md, n = particles.shape
    pairs = (md + 1) // 2
    n_chunks = (n + CHUNK - 1) // CHUNK
    base_z = hash_seed(seed_normals)
    for c in prange(n_chunks):
        start = c * CHUNK
        stop = min(n, start + CHUNK)
        size = stop - start
        if mode != 2:
            _ancestors_from_points_below(below[0], ancestors, start, stop)
        z = np.empty((2, size), np.float32)
        chosen = ancestors[start:stop]
        for q in range(pairs):
            counter = np.uint64(q * n + start)
            for jl in range(size):
                x, y = normal_pair(base_z, counter + np.uint64(jl))
                z[0, jl] = x
                z[1, jl] = y
            for h in range(2):
                e = 2 * q + h
                if e < md:
                    source = particles[e]
                    target = out[e, start:stop]
                    scale = jitter_std[e]
                    centre = (1.0 - shrink) * mean[e]
                    noise = z[h]
                    if shrink == 1.0:
                        for jl in range(size):
                            target[jl] = source[chosen[jl]] + scale * noise[jl]
                    else:
                        for jl in range(size):
                            target[jl] = shrink * source[chosen[jl]] + centre + scale * noise[jl]


# ------------------------------------------------------- per-motor weighting
#
# ``weighting="per_motor"``: the Gaussian likelihood factorises over the
# motors (``log w = sum_k log w_k`` with ``log w_k = -(u_k - rho_k chi)^2 /
# (2 sigma^2)``) and the prior is independent per entry, so the posterior is
# a product over the rows ``rho_k`` of the inverse Jacobian. Each row then
# has its own weights, CDF, ancestors and kernel move with the row's weighted
# d x d covariance. Same passes as above, one set per row; buffers are
# row-major: ``loglik``, ``wloc``, ``cdfloc``, ``ancestors`` (m, N),
# ``chunk_max``, ``factor``, ``offset`` (m, C).


@njit(parallel=True, fastmath=True, **_JIT)
def weigh_rows(particles, u, chi, log_scale, noise_ratio, loglik, wloc, cdfloc, chunk_max,
               chunk_sums, chunk_moments):
    """Pass 1 of the per-motor update.

    For each chunk ``c`` and motor ``k``: ``e_i = u_k - rho_{k,i} @ chi``, the
    log likelihood ``log_scale * e_i^2`` (into ``loglik[k]``; with a non-zero
    ``noise_ratio`` (d,) ``log_scale * e_i^2 / f_i - log(f_i) / 2`` with
    ``f_i = 1 + sum_c noise_ratio_c rho_{k,i,c}^2``, as in :func:`weigh`), the chunk's
    maximum ``chunk_max[k, c]``, the local weights and CDF (``wloc[k]``,
    ``cdfloc[k]``); ``chunk_sums[c, k]`` holds sum w, sum w^2, sum w e and
    sum w e^2; ``chunk_moments[c, k]`` (length d (d + 2)) holds sum w delta_a
    (d), sum w delta_a delta_b (d x d, row-major) and the shift K_a (d), with
    ``delta = rho_k - K`` about the chunk's heaviest particle for this motor.
    """
    md, n = particles.shape
    m = u.shape[0]
    d = chi.shape[0]
    n_chunks = chunk_max.shape[1]
    for c in prange(n_chunks):
        start = c * CHUNK
        stop = min(n, start + CHUNK)
        size = stop - start
        err = np.empty(size)
        weighted = np.empty(size)
        delta = np.empty((d, size))
        propagate = np.any(noise_ratio > 0.0)
        factor = np.empty(size if propagate else 0)
        for k in range(m):
            lik = loglik[k, start:stop]
            weight = wloc[k, start:stop]
            cdf = cdfloc[k, start:stop]
            err[:] = u[k]
            for col in range(d):
                row = particles[k * d + col, start:stop]
                x = chi[col]
                for i in range(size):
                    err[i] -= np.float64(row[i]) * x
            if propagate:
                noise_factor(particles, k, start, stop, noise_ratio, factor)
            top = -np.inf
            heaviest = 0
            for i in range(size):
                if propagate:
                    value = log_scale * err[i] * err[i] / factor[i] - 0.5 * np.log(factor[i])
                else:
                    value = log_scale * err[i] * err[i]
                lik[i] = value
                if value > top:
                    top = value
                    heaviest = i
            chunk_max[k, c] = top
            s_w2 = 0.0
            s_e = 0.0
            s_e2 = 0.0
            for i in range(size):
                w = exp_nonpositive(lik[i] - top)
                weight[i] = w
                s_w2 += w * w
                we = w * err[i]
                s_e += we
                s_e2 += we * err[i]
            s_w = 0.0
            for i in range(size):
                s_w += weight[i]
                cdf[i] = s_w
            chunk_sums[c, k, 0] = s_w
            chunk_sums[c, k, 1] = s_w2
            chunk_sums[c, k, 2] = s_e
            chunk_sums[c, k, 3] = s_e2
            moments = chunk_moments[c, k]
            for a in range(d):
                row = particles[k * d + a, start:stop]
                shift = np.float64(row[heaviest])
                moments[d + d * d + a] = shift
                da = delta[a]
                for i in range(size):
                    da[i] = np.float64(row[i]) - shift
            for a in range(d):
                # sum w delta_a, then sum (w delta_a) delta_b for b >= a, up to
                # three b per pass over the chunk (fewer loads per product).
                da = delta[a]
                s1 = 0.0
                for i in range(size):
                    x = weight[i] * da[i]
                    weighted[i] = x
                    s1 += x
                moments[a] = s1
                b = a
                while b < d:
                    width = min(3, d - b)
                    d0 = delta[b]
                    d1 = delta[b + 1] if width > 1 else d0
                    d2 = delta[b + 2] if width > 2 else d0
                    s0 = 0.0
                    s1 = 0.0
                    s2 = 0.0
                    if width == 3:
                        for i in range(size):
                            x = weighted[i]
                            s0 += x * d0[i]
                            s1 += x * d1[i]
                            s2 += x * d2[i]
                    elif width == 2:
                        for i in range(size):
                            x = weighted[i]
                            s0 += x * d0[i]
                            s1 += x * d1[i]
                    else:
                        for i in range(size):
                            s0 += weighted[i] * d0[i]
                    sums = (s0, s1, s2)
                    for t in range(width):
                        moments[d + a * d + b + t] = sums[t]
                        moments[d + (b + t) * d + a] = sums[t]
                    b += width


@njit(**_JIT)
def combine_rows(chunk_max, chunk_sums, chunk_moments, factor, offset, totals, mean, cov, std):
    """Serial step of the per-motor update: each motor's chunks rescaled and merged.

    Writes ``factor``, ``offset`` (m, C), ``totals`` (m,), the weighted
    ``mean`` and ``std`` (flat m*d) and ``cov`` (m, d, d), each row's
    weighted covariance (chunks merged exactly); returns ``(ess, mean_error,
    prediction_std)``: the smallest of the motors' effective sample sizes,
    ``sqrt(sum_k E_k[e_k^2])`` and ``sqrt(sum_k Var_k(e_k))`` (each motor's
    expectation under its own weights).
    """
    m, n_chunks = chunk_max.shape
    d = cov.shape[1]
    ess = np.inf
    mean_square = 0.0
    variance = 0.0
    centre = np.empty(d)
    for k in range(m):
        top = -np.inf
        for c in range(n_chunks):
            top = max(top, chunk_max[k, c])
        total = 0.0
        total2 = 0.0
        s_e = 0.0
        s_e2 = 0.0
        for c in range(n_chunks):
            f = np.exp(chunk_max[k, c] - top)
            factor[k, c] = f
            offset[k, c] = total
            total += f * chunk_sums[c, k, 0]
            total2 += f * f * chunk_sums[c, k, 1]
            s_e += f * chunk_sums[c, k, 2]
            s_e2 += f * chunk_sums[c, k, 3]
        totals[k] = total
        ess = min(ess, total * total / total2)
        first = s_e / total
        mean_square += s_e2 / total
        variance += max(s_e2 / total - first * first, 0.0)
        for a in range(d):
            acc = 0.0
            for c in range(n_chunks):
                weight = chunk_sums[c, k, 0]
                if factor[k, c] * weight > 0.0:
                    acc += factor[k, c] * weight * (
                        chunk_moments[c, k, d + d * d + a] + chunk_moments[c, k, a] / weight)
            centre[a] = acc / total
        for a in range(d):
            for b in range(a, d):
                m2 = 0.0
                for c in range(n_chunks):
                    weight = chunk_sums[c, k, 0]
                    if factor[k, c] * weight > 0.0:
                        offset_a = chunk_moments[c, k, a] / weight
                        offset_b = chunk_moments[c, k, b] / weight
                        within = chunk_moments[c, k, d + a * d + b] - weight * offset_a * offset_b
                        if a == b:
                            within = max(within, 0.0)
                        between_a = chunk_moments[c, k, d + d * d + a] + offset_a - centre[a]
                        between_b = chunk_moments[c, k, d + d * d + b] + offset_b - centre[b]
                        m2 += factor[k, c] * (within + weight * between_a * between_b)
                cov[k, a, b] = m2 / total
                cov[k, b, a] = m2 / total
            mean[k * d + a] = centre[a]
            std[k * d + a] = np.sqrt(max(cov[k, a, a], 0.0))
    return ess, np.sqrt(mean_square), np.sqrt(variance)


@njit(**_JIT)
def kernel_cholesky_rows(cov, scale, floor_variance, root):
    """``root[k]``: the lower-triangular Cholesky factor of ``scale cov[k] + floor_variance[k]``.

    Returns False (``root`` then undefined) if a row's matrix is not
    numerically positive definite; the caller repairs it.
    """
    m, d, _ = cov.shape
    for k in range(m):
        for a in range(d):
            for b in range(a + 1):
                s = scale * cov[k, a, b] + floor_variance[k, a, b]
                for c in range(b):
                    s -= root[k, a, c] * root[k, b, c]
                if a == b:
                    if not s > 0.0:
                        return False
                    root[k, a, a] = np.sqrt(s)
                else:
                    root[k, a, b] = s / root[k, b, b]
            for b in range(a + 1, d):
                root[k, a, b] = 0.0
    return True


@njit(parallel=True, **_JIT)
def points_below_rows(cdfloc, factor, offset, totals, mode, systematic_u, seed_uniforms, below):
    """The inverse CDF turned around: for each particle, how many resampling points lie at or below its CDF.

    With row ``k``'s global CDF ``C_i = offset[k, c] + factor[k, c] *
    cdfloc[k, i]`` (``c`` the chunk of ``i``) and the sorted points ``p_j =
    min((j + U_j) T_k / N, T_k (1 - 2^-52))`` (``T_k = totals[k]``; ``U_j``
    the stratified uniform keyed by ``k * N + j``, or ``systematic_u[k]`` in
    mode 1), ``below[k, i] = #{j : p_j <= C_i}``. Only the stratum ``t =
    floor(C_i N / T_k)`` needs a look: every point of a lower stratum is
    below ``C_i`` and every point of a higher one above it, so ``below = t +
    [p_t <= C_i]`` (one hash per particle, no search). Rounding at a stratum
    boundary could only matter for a ``U`` within 1e-16 of 0 or 1.
    ``below[k]`` is non-decreasing in ``i``; :func:`resample_move_rows`
    turns it into ancestors. Modes 0 and 1 only.
    """
    m, n = cdfloc.shape
    n_chunks = factor.shape[1]
    base_u = hash_seed(seed_uniforms)
    for c in prange(n_chunks):
        start = c * CHUNK
        stop = min(n, start + CHUNK)
        for k in range(m):
            f = factor[k, c]
            o = offset[k, c]
            limit = totals[k] * (1.0 - 2.0**-52)
            step = totals[k] / n
            inverse_step = n / totals[k]
            key = np.uint64(k * n)
            fixed_u = systematic_u[k]
            row = cdfloc[k, start:stop]
            out = below[k, start:stop]
            for i in range(stop - start):
                value = o + f * row[i]
                stratum = np.int64(value * inverse_step)
                if mode == 0:
                    uniform = uniform53(base_u, key + np.uint64(stratum))
                else:
                    uniform = fixed_u
                point = min((stratum + uniform) * step, limit)
                out[i] = stratum + np.int64(point <= value)


@njit(**_JIT)
def _ancestors_from_points_below(below, ancestors, start, stop):
    """``ancestors[j] = min(#{i : below[i] <= j}, N - 1)`` for ``start <= j < stop``.

    ``below`` (N,) is non-decreasing (from :func:`points_below_rows`): a
    binary search finds the particles below the first point, a histogram of
    the following particles' ``below`` values and its running sum give the
    rest (no data-dependent branch per output, unlike a merge walk).
    """
    n = below.shape[0]
    counts = np.zeros(stop - start, np.int64)
    first = np.searchsorted(below, start, side="left")
    i = first
    while i < n:
        j = below[i]
        if j >= stop:
            break
        counts[j - start] += 1
        i += 1
    running = first
    for jl in range(stop - start):
        running += counts[jl]
        ancestors[start + jl] = min(running, n - 1)


@njit(parallel=True, fastmath=True, **_JIT)
def resample_move_rows(particles, out, below, mode, ancestors, seed_normals, shrink, mean, root):
    """Pass 2 of the per-motor update: each row resampled and moved on its own.

    Per motor ``k``: in modes 0 and 1 the ancestor of output particle ``j``
    is ``a_kj = min(#{i : below[k, i] <= j}, N - 1)``, the first particle
    whose CDF lies above the point ``p_j`` (``below`` from
    :func:`points_below_rows`; the same ancestors as a walk of the inverse
    CDF, without its unpredictable branches): for each chunk of outputs a
    binary search for the particles below its first point, a histogram of
    the following particles' ``below`` values and its running sum; they are
    written into ``ancestors[k]``. In mode 2 the ancestors are read from
    ``ancestors[k]``. Then ``out_kj = shrink rho_{k, a_kj} + (1 - shrink)
    mean_k + root_k @ z_kj`` with ``root`` (m, d, d) the lower-triangular
    Cholesky factor of the row's kernel covariance (only its lower triangle
    is read) and ``z`` the same counter-keyed normals as
    :func:`resample_move` (entry ``k * d + b`` of output particle ``j``).
    """
    md, n = particles.shape
    m = root.shape[0]
    d = root.shape[1]
    pairs = (md + 1) // 2
    n_chunks = (n + CHUNK - 1) // CHUNK
    base_z = hash_seed(seed_normals)
    for c in prange(n_chunks):
        start = c * CHUNK
        stop = min(n, start + CHUNK)
        size = stop - start
        if mode != 2:
            for k in range(m):
                _ancestors_from_points_below(below[k], ancestors[k], start, stop)
        z = np.empty((md, size), np.float32)
        for q in range(pairs):
            counter = np.uint64(q * n + start)
            for jl in range(size):
                x, y = normal_pair(base_z, counter + np.uint64(jl))
                z[2 * q, jl] = x
                if 2 * q + 1 < md:
                    z[2 * q + 1, jl] = y
        for k in range(m):
            # Correlate the row's normals in place, z_k <- L_k z_k, from the
            # last entry up (L_k lower triangular: entry a needs z_b, b <= a).
            for a in range(d - 1, -1, -1):
                za = z[k * d + a]
                diagonal = np.float32(root[k, a, a])
                if a == 0:
                    for jl in range(size):
                        za[jl] *= diagonal
                else:
                    s = np.float32(root[k, a, 0])
                    z0 = z[k * d]
                    for jl in range(size):
                        za[jl] = diagonal * za[jl] + s * z0[jl]
                for b in range(1, a):
                    s = np.float32(root[k, a, b])
                    if s != 0.0:
                        zb = z[k * d + b]
                        for jl in range(size):
                            za[jl] += s * zb[jl]
            chosen = ancestors[k, start:stop]
            for a in range(d):
                e = k * d + a
                source = particles[e]
                target = out[e, start:stop]
                centre = (1.0 - shrink) * mean[e]
                noise = z[e]
                for jl in range(size):
                    target[jl] = shrink * source[chosen[jl]] + centre + noise[jl]
