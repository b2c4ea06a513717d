"""The inverse-Jacobian particle filter (Algorithm 1 of the paper), fast.

Recommended import::

    from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter

    pf = InverseJacobianParticleFilter(prior, rng=np.random.default_rng(seed))
    while not pf.converged:
        u, chi_delta = explore()          # a random motor move and the POM delta it caused
        record = pf.update(u, chi_delta)  # a FilterUpdate, for logging
    inverse_jacobian = pf.estimate()      # (m, d) float64

A particle is an ``(m, d)`` inverse Jacobian ``rho`` (m motors, d = 3 for task
space ``"position"``, 6 for ``"pose"``); the prior
(:class:`ijpf_drake.core.prior.InverseJacobianPrior`) fixes ``(m, d)``, and
every ``u`` (``(m,)``, radians) and ``chi_delta`` (``(d,)``) must match it.

What one :meth:`~InverseJacobianParticleFilter.update` does (Algorithm 1,
lines 7-9, with ``weighting="joint"``; the default is described below):

1. **Predict** ``u_pred_i = rho_i @ chi_delta`` for every particle.
2. **Weigh** with Eq. 8, in log space. Two likelihoods:

   ``likelihood="gaussian"`` (the default)
       ``log w_i = -||u - u_pred_i||^2 / (2 sigma^2)``, a Gaussian radial
       basis function -- what the paper's text says it uses.
   ``likelihood="paper_norm"``
       ``log w_i = -||u - u_pred_i|| / (2 sigma^2)``, Eq. 8 exactly as
       printed (the norm, not its square).

   ``sigma`` is in motor radians; the default (:data:`DEFAULT_SIGMA`,
   3e-3 rad) is about twice the scale of ``||u - J^+ chi_delta||`` for the
   true inverse Jacobian under AprilTag-level noise (0.05 mm) on the
   synthetic problems of :mod:`ijpf_drake.core.synthetic` (a mildly tempered
   likelihood survives the first, very informative, updates better). The
   Gaussian is the default: it is the correct likelihood for Gaussian noise,
   and it converges far better in the study below; the printed norm form is
   much more peaked for the same ``sigma`` and collapses the cloud.
   **The POM noise through the particle** (``chi_noise``, default 0: off).
   Eq. 8 treats ``chi_delta`` as exact, but it is the difference of two noisy
   POM measurements, so ``u_k - rho_k @ chi_delta`` has the extra variance
   ``sum_c rho_kc^2 chi_noise_c^2`` (``chi_noise_c`` the std of entry ``c``
   of the delta's noise, about sqrt(2) times the POM's). Where that is
   larger than ``sigma^2`` -- the simulated Model O: ``rho`` entries of about
   400 rad/m times 0.07 mm give 0.03 rad, against a ``sigma`` of 0.002 -- the
   plain likelihood prefers particles with small entries whatever the data
   (the errors-in-variables bias), and the weights collapse on whichever
   such particle fits the noise. With ``chi_noise`` set, each motor's term
   is the Gaussian of that particle's own variance, ``-(u_k -
   rho_k chi)^2 / (2 s_k^2) - log(s_k)`` with ``s_k^2 = sigma^2 + sum_c
   rho_kc^2 chi_noise_c^2``; ``sigma`` is then the motors' own noise
   (unmodelled motion). The cross-motor correlation of the propagated noise
   is ignored (each motor's term on its own, as the per-motor weighting
   needs). Gaussian likelihood only.
3. **Normalise** by log-sum-exp: the weights never underflow all at once and
   never become NaN, however far every particle is from the data.
4. **Resample** with any scheme of :mod:`ijpf_drake.core.resampling`
   (``resampling="stratified"``, the paper's, by default).
5. **Move** every resampled particle by Gaussian noise with the weighted
   per-entry std of the weighed cloud (the paper's jitter), in one of three
   modes.

Per-motor weighting (``weighting="per_motor"``, the default with the
Gaussian likelihood). With the Gaussian likelihood the log weight is a sum
over the motors, ``-sum_k (u_k - rho_k chi_delta)^2 / (2 sigma^2)``, and the
prior is independent per entry, so the posterior over ``rho`` is exactly the
product of the posteriors of its rows ``rho_k`` (one per motor). The filter
then keeps, for each row, its own weights, effective sample size,
resampling and move; the move uses the row's weighted ``d x d``
covariance (``a rho_k,anc + (1 - a) mean_k + L_k z`` with ``L_k L_k^T = h^2
Sigma_k + diag(floor_k^2)`` for ``"roughened"``, ``Sigma_k +
diag(floor_k^2)`` for ``"floor"``, ``Sigma_k`` for ``"paper"``), so the
jitter follows the narrow, correlated ridge that ill-conditioned moves leave
in each row instead of jumping off it entry by entry. Each row is a d- (3 or
6-) dimensional filter instead of one m*d- (9 or 18-) dimensional one, and
its weights do not collapse on the other rows' luck. The rows of a particle
are therefore not one joint draw (their product is the posterior).
:attr:`FilterUpdate.effective_sample_size` is then the smallest of the
rows', and ``mean_particle_error`` is ``sqrt(sum_k E_k[e_k^2])`` under each
row's weights. ``weighting="joint"`` is Algorithm 1 as printed (one weight
per particle, the per-entry jitter below); ``likelihood="paper_norm"`` does
not factorise over the motors and needs it (``weighting=None`` picks
``"per_motor"`` for the Gaussian and ``"joint"`` for the norm).

The paper's jitter is fragile, for two reasons. It adds the cloud's whole
variance again at every update, so along every direction the move does not
inform the cloud's variance doubles (and an inverse Jacobian has m*d = 9 or
18 entries, of which one move informs m); and where an update collapses the
cloud onto a few particles, the weighted std (the jitter) is then whatever
float rounding leaves, and a cloud that collapsed onto a wrong particle can no
longer move. Three jitter modes:

``jitter="roughened"`` (the default)
    a kernel move that keeps the cloud's mean and variance (Liu and West's
    shrinkage): ``rho_new = a rho_anc + (1 - a) mean + s z`` with
    ``a = sqrt(1 - h^2)`` and ``s_e = max(h * weighted_std_e,
    min_jitter_relative * prior.std_e)``; ``h`` is ``jitter_bandwidth``
    (default :data:`DEFAULT_JITTER_BANDWIDTH`, 0.3). The floor is relative to
    the prior's width of each entry (scale-free per entry, and well defined
    for entries near zero, unlike a floor relative to ``|estimate|``);
    ``min_jitter_relative`` defaults to 1e-3.
``jitter="floor"``
    the paper's jitter with only the floor:
    ``s_e = max(weighted_std_e, min_jitter_relative * prior.std_e)``.
``jitter="paper"``
    the weighted std exactly as printed, no floor, no shrinkage.

Convergence (Eq. 9) needs ``patience`` (3) consecutive updates whose spread
statistic is below ``epsilon``; :attr:`FilterUpdate.spread` reports it:

* ``jitter="paper"``: the statistic is Eq. 9 itself, the Frobenius norm of the
  weighted per-entry std of the weighed cloud, and ``epsilon`` defaults to the
  paper's 9e-15.
* ``jitter="roughened"`` or ``"floor"``: with a floor on the jitter an
  absolute std of 9e-15 is never reached, and the per-entry std of a pose
  inverse Jacobian includes directions no data can inform, so the statistic
  is the spread of what the particles *predict* instead: the weighted std of
  the predicted move ``rho_i @ chi_delta`` (root of the summed per-motor
  variances) over ``||u||``, i.e. how much the particles disagree about the
  move just made, relative to it. ``epsilon`` defaults to
  :data:`DEFAULT_RELATIVE_EPSILON` (0.2): with AprilTag-level noise the
  prediction of a move has a relative error of about 1/8 in the weakest
  direction, so a cloud that agrees to 20 % for three moves in a row has
  learnt what the data can teach.

:meth:`~InverseJacobianParticleFilter.estimate` is the weighted average of the
last weighed cloud (Algorithm 1's ``Avg(rho, w)``; averaging before the
resampling and the jitter avoids their extra noise), or the mean of the
initial particles before the first update.

Backends. This class holds the options, the estimate and the convergence
test and sequences an update; the cloud and the arithmetic of one update live
in a backend, one module each beside it: :mod:`ijpf_drake.core._numba_backend`
(over :mod:`ijpf_drake.core._filter_kernels`),
:mod:`ijpf_drake.core._numpy_backend` and :mod:`ijpf_drake.core._torch_backend`.
``backend="numba"`` (the default) runs an update as two fused
parallel passes over float32 (or float64) particles with float64 sums, with a counter-based Gaussian
generator keyed by particle index and seeded per update from ``rng``, so a
seed gives the same result for any number of threads. ``backend="numpy"`` is
the plain vectorised path (``numpy.random.Generator`` normals and
:mod:`ijpf_drake.core.resampling`); the two agree in distribution, not
bitwise. ``dtype`` (``np.float32`` by default, or ``np.float64``) is the
storage precision of the particles; sums, the estimate and the spread are
float64 either way. The numba backend uses numba's thread pool (set its size
with ``numba.set_num_threads``); on a machine other jobs keep busy, one
thread is far faster than two (each parallel region waits for its slowest
thread), see ``ijpf bench filter --threads``.

``backend="torch"`` (PyTorch, optional: ``pip install -e ".[gpu]"``; without
it the filter raises an ``ImportError`` saying so) runs the same update on
``device`` ``"auto"`` (a CUDA device where PyTorch sees one, else the CPU),
``"cpu"`` or ``"cuda"``: the cloud lives on the device, every draw comes from
a ``torch.Generator`` seeded from ``rng``, and one vector of statistics comes
back per update (:mod:`ijpf_drake.core._torch_backend`). On CUDA the update is
compiled (``torch.compile``) and captured as a CUDA graph, so that a step is a
few kernel launches; on the CPU it is plain eager torch. It agrees with the
other two in distribution, not bitwise. ``device`` is ``"auto"`` or ``"cpu"``
for the numba and NumPy backends (they run on the CPU).

Failure rates: ``ijpf bench filter --study`` runs every (weighting, jitter,
likelihood) variant on the same synthetic problems (N = 10,000, 20 updates,
condition numbers 1, 5, 20 and 50, prior mean off by 30 %, 0.05 mm noise)
and counts a run as failed when its estimate is more than 20 % off (relative
Frobenius error for position; for pose, where part of the inverse Jacobian
is not identifiable, the motion error ``||rho J - I|| / sqrt(m)``), and
prints beside them the exact Gaussian posterior mean of the same prior and
data (:func:`ijpf_drake.core.synthetic.gaussian_posterior_mean`), the
information limit. :data:`FAILURE_RATES` holds the table measured with
``ijpf bench filter --study --study_seeds 25`` when this was written. In
short: the default (per-motor, roughened, Gaussian) is at the information
limit: for position no run above 10 % (median error 0.033, the exact
posterior's 0.032), converged in all 100 runs (median at update 6); for pose
29 % of the runs above 10 % against 24 % for the exact posterior (median
0.065 against 0.063: with 0.05 mm noise 20 moves do not pin the 3 x 6
inverse to 10 % in every problem, for any estimator). Algorithm 1 as
printed (``weighting="joint"``) with the roughened jitter fails 7 % / 33 %
(position / pose) and is above 10 % in 17 % / 57 % of the runs, mostly at
condition numbers 20 and 50; with the paper's jitter as printed 82 % / 100 %
(the variance doubling described above), with only the floor 82 % / 100 %;
``paper_norm`` at the default ``sigma`` 77-96 % in every jitter mode (the
norm makes the likelihood so peaked that the cloud collapses at the first
update and "converges" at update 3-5 on a wrong particle). Given its own
scale (``--study_sigma 0.04``, so that ``2 sigma^2`` is the size of a good
particle's residual) ``paper_norm`` with the roughened jitter was about as
accurate as the joint Gaussian (failures 5 % / 27.5 % over 40 runs per row)
but only about half its runs passed the convergence test within 20 updates.
Hence the Gaussian default, and per-motor weights with it.

Errors: a wrong-shaped or non-finite ``u`` or ``chi_delta``, a prior that is
not an :class:`~ijpf_drake.core.prior.InverseJacobianPrior`, an unknown
scheme, likelihood, jitter, backend or device name, ``device="cuda"``
without ``backend="torch"`` or without a CUDA device, ``sigma <= 0``,
``n_particles < 1`` and every other bad option raise :class:`ValueError`
naming the value and what was expected.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ijpf_drake.core import resampling
from ijpf_drake.core.prior import InverseJacobianPrior

__all__ = [
    "BACKENDS",
    "DEFAULT_JITTER_BANDWIDTH",
    "DEFAULT_RELATIVE_EPSILON",
    "DEFAULT_SIGMA",
    "DEVICES",
    "FAILURE_RATES",
    "FilterUpdate",
    "InverseJacobianParticleFilter",
    "JITTERS",
    "LIKELIHOODS",
    "PAPER_EPSILON",
    "WEIGHTINGS",
]

LIKELIHOODS = ("gaussian", "paper_norm")
"""Names of the likelihoods of Eq. 8: squared norm (default) or norm."""

JITTERS = ("roughened", "floor", "paper")
"""Names of the jitter modes: kernel shrinkage with a floor (default), the
paper's jitter with a floor, or the paper's jitter as printed."""

WEIGHTINGS = ("per_motor", "joint")
"""Names of the weightings: one weight per particle and motor row (default with
the Gaussian likelihood) or one weight per particle (Algorithm 1 as printed)."""

BACKENDS = ("numba", "numpy", "torch")
"""Names of the backends: fused numba kernels (default), plain NumPy, or PyTorch
on the CPU or a GPU (optional)."""

DEVICES = ("auto", "cpu", "cuda")
"""Names of the devices: ``"auto"`` (CUDA where the torch backend sees it, else the
CPU), ``"cpu"``, ``"cuda"`` (the torch backend only)."""

DEFAULT_SIGMA = 3e-3
"""Default ``sigma`` of Eq. 8, motor radians."""

PAPER_EPSILON = 9e-15
"""The paper's convergence threshold on the absolute spread (``jitter="paper"``)."""

DEFAULT_RELATIVE_EPSILON = 0.2
"""Default threshold on the relative prediction spread (``jitter`` other than ``"paper"``)."""

DEFAULT_JITTER_BANDWIDTH = 0.3
"""Default kernel bandwidth ``h`` of ``jitter="roughened"``."""

FAILURE_RATES = """\
failure rate = fraction of runs whose estimate is > 20% off after 20 updates (N = 10000, default sigma, condition numbers 1, 5, 20, 50; pose: identifiable motion error); '> 10%' the fraction above the issue's target; weighting 'exact' is the exact Gaussian posterior mean of the same data (the information limit)

task space weighting jitter     likelihood   runs  failures   > 10% median err converged at (median)
----------------------------------------------------------------------------------------------------
position   per_motor roughened  gaussian      100     0.0%   0.0%      0.033      100%         6.0
position   per_motor floor      gaussian      100     6.0%  30.0%      0.074       10%        13.0
position   per_motor paper      gaussian      100     6.0%  31.0%      0.073        0%         nan
position   joint     roughened  gaussian      100     7.0%  17.0%      0.048       93%         8.0
position   joint     roughened  paper_norm    100    87.0%  99.0%      0.323       97%         4.0
position   joint     floor      gaussian      100    82.0%  99.0%      0.424        7%         9.0
position   joint     floor      paper_norm    100    77.0%  96.0%      0.318       98%         5.0
position   joint     paper      gaussian      100    82.0%  99.0%      0.421        0%         nan
position   joint     paper      paper_norm    100    80.0%  97.0%      0.329       33%         4.0
position   exact     -          gaussian      100     0.0%   0.0%      0.032         -         nan
pose       per_motor roughened  gaussian      100     5.0%  29.0%      0.065      100%         7.0
pose       per_motor floor      gaussian      100     2.0%  43.0%      0.094       13%        12.0
pose       per_motor paper      gaussian      100     1.0%  44.0%      0.096        0%         nan
pose       joint     roughened  gaussian      100    33.0%  57.0%      0.130       93%         9.0
pose       joint     roughened  paper_norm    100    96.0% 100.0%      0.775       96%         4.0
pose       joint     floor      gaussian      100   100.0% 100.0%      1.332       20%         7.0
pose       joint     floor      paper_norm    100    96.0%  99.0%      0.670       93%         5.0
pose       joint     paper      gaussian      100   100.0% 100.0%      1.348        1%         4.0
pose       joint     paper      paper_norm    100    96.0% 100.0%      0.731       36%         3.5
pose       exact     -          gaussian      100     4.0%  24.0%      0.063         -         nan
"""
"""Output of ``ijpf bench filter --study --study_seeds 25`` (numba backend,
float32, seed 0) when this module was written: 25 problems per condition
number, 4 condition numbers, so 100 runs per row."""


@dataclasses.dataclass(frozen=True)
class FilterUpdate:
    """What one :meth:`InverseJacobianParticleFilter.update` did.

    Attributes:
        iteration: updates done so far, this one included (1 for the first).
        effective_sample_size: ``1 / sum w_i^2`` of the normalised weights,
            in ``[1, N]``.
        spread: the convergence statistic compared with ``epsilon`` (the
            absolute Eq. 9 norm for ``jitter="paper"``, the relative
            prediction spread otherwise; see the module docstring).
        prediction_error: ``||u - rho_hat @ chi_delta||`` (rad) with
            ``rho_hat`` the estimate *before* this update: how well the model
            predicted a move it had not seen.
        mean_particle_error: the weighted mean of ``||u - rho_i @ chi_delta||``
            over the particles (rad).
        converged: :attr:`InverseJacobianParticleFilter.converged` after it.
        relative_spread: the posterior's relative motion spread of the shared
            convergence test (:mod:`ijpf_drake.core.convergence`); None where
            the filter does not compute it (Algorithm 1's filter).
        predictive: the one-step-ahead predictive check's statistic over its
            window, per degree of freedom (about 1 when the moves are
            predicted within their noise); None where not computed.
        step_motor_std_rad: the posterior std of the motor error of a 1 mm
            POM step (rad); None where not computed.
        stages: tempering stages (each a resampling and a move) this update
            needed; None for filters without tempering.
        acceptance: the Metropolis-Hastings acceptance rate of those moves
            (None when there was none).
    """

    iteration: int
    effective_sample_size: float
    spread: float
    prediction_error: float
    mean_particle_error: float
    converged: bool
    relative_spread: float | None = None
    predictive: float | None = None
    step_motor_std_rad: float | None = None
    stages: int | None = None
    acceptance: float | None = None


def _positive_integer(value, *, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _positive_number(value, *, name: str, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        relation = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {relation}, got {value!r}")
    return value


def _choice(value, *, name: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; expected one of {list(choices)!r}")
    return value


class InverseJacobianParticleFilter:
    """Algorithm 1: self-identification of an ``(m, d)`` inverse Jacobian.

    Args:
        prior: the :class:`~ijpf_drake.core.prior.InverseJacobianPrior` the
            initial particles are drawn from; it defines ``(m, d)``.
        n_particles: N, an integer >= 1 (the paper: 10,000).
        sigma: ``sigma`` of Eq. 8 in motor radians, > 0 (default
            :data:`DEFAULT_SIGMA`).
        epsilon: convergence threshold, > 0 (default :data:`PAPER_EPSILON`
            for ``jitter="paper"``, :data:`DEFAULT_RELATIVE_EPSILON` for
            ``jitter="roughened"``).
        patience: consecutive updates below ``epsilon`` to converge (the
            paper: 3).
        resampling: a scheme name of :data:`ijpf_drake.core.resampling.SCHEMES`.
        likelihood: ``"gaussian"`` or ``"paper_norm"``.
        jitter: ``"roughened"``, ``"floor"`` or ``"paper"``.
        min_jitter_relative: the jitter floor relative to the prior std,
            > 0 (ignored for ``jitter="paper"``).
        dtype: particle storage, ``np.float32`` or ``np.float64``.
        rng: the ``numpy.random.Generator`` every draw comes from.
        backend: ``"numba"``, ``"numpy"`` or ``"torch"``.
        jitter_bandwidth: the kernel bandwidth ``h`` of
            ``jitter="roughened"``, in (0, 1].
        weighting: ``"per_motor"`` or ``"joint"``; None picks
            ``"per_motor"`` for the Gaussian, ``"joint"`` for the norm.
        chi_noise: the std of the noise on each entry of ``chi_delta``
            (chi's units), a number or ``d`` numbers, >= 0; 0 (the default)
            leaves Eq. 8 as it is, otherwise it is propagated through each
            particle (see the module docstring). Gaussian likelihood only.
        device: ``"auto"``, ``"cpu"`` or ``"cuda"``; where the torch
            backend keeps the cloud (the other backends run on the CPU).

    Raises:
        ValueError: any bad option (the message shows it).
        ImportError: ``backend="torch"`` without PyTorch installed.
    """

    def __init__(
        self,
        prior: InverseJacobianPrior,
        *,
        n_particles: int = 10_000,
        sigma: float = DEFAULT_SIGMA,
        epsilon: float | None = None,
        patience: int = 3,
        resampling: str = resampling.DEFAULT_SCHEME,
        likelihood: str = "gaussian",
        jitter: str = "roughened",
        min_jitter_relative: float = 1e-3,
        dtype=np.float32,
        rng: np.random.Generator,
        backend: str = "numba",
        jitter_bandwidth: float = DEFAULT_JITTER_BANDWIDTH,
        weighting: str | None = None,
        chi_noise=0.0,
        device: str = "auto",
    ) -> None:
        if not isinstance(prior, InverseJacobianPrior):
            raise ValueError(f"prior must be an InverseJacobianPrior, got {prior!r}")
        self._prior = prior
        self._n = _positive_integer(n_particles, name="n_particles")
        self._sigma = _positive_number(sigma, name="sigma")
        self._likelihood = _choice(likelihood, name="likelihood", choices=LIKELIHOODS)
        self._jitter = _choice(jitter, name="jitter", choices=JITTERS)
        if weighting is None:
            weighting = "per_motor" if self._likelihood == "gaussian" else "joint"
        self._weighting = _choice(weighting, name="weighting", choices=WEIGHTINGS)
        if self._weighting == "per_motor" and self._likelihood != "gaussian":
            raise ValueError(
                f"weighting='per_motor' needs likelihood='gaussian' (the norm of Eq. 8 "
                f"as printed does not factorise over the motors), got likelihood="
                f"{likelihood!r}; use weighting='joint'"
            )
        if epsilon is None:
            epsilon = PAPER_EPSILON if self._jitter == "paper" else DEFAULT_RELATIVE_EPSILON
        self._epsilon = _positive_number(epsilon, name="epsilon")
        self._chi_noise = _chi_noise(chi_noise, prior.shape[1])
        if self._chi_noise.any() and self._likelihood != "gaussian":
            raise ValueError(
                f"chi_noise needs likelihood='gaussian' (the noise is propagated into "
                f"its variance), got likelihood={likelihood!r} with chi_noise="
                f"{self._chi_noise.tolist()!r}")
        self._patience = _positive_integer(patience, name="patience")
        self._scheme = _resampling_scheme(resampling)
        self._min_jitter_relative = _positive_number(
            min_jitter_relative, name="min_jitter_relative"
        )
        self._bandwidth = _positive_number(jitter_bandwidth, name="jitter_bandwidth")
        if self._bandwidth > 1.0:
            raise ValueError(f"jitter_bandwidth must be in (0, 1], got {jitter_bandwidth!r}")
        if self._jitter == "roughened":
            self._shrink = math.sqrt(1.0 - self._bandwidth**2)
            self._jitter_factor = self._bandwidth
        else:
            self._shrink = 1.0
            self._jitter_factor = 1.0
        try:
            self._dtype = np.dtype(dtype)
        except TypeError as error:
            raise ValueError(f"dtype must be np.float32 or np.float64, got {dtype!r}") from error
        if self._dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"dtype must be np.float32 or np.float64, got {dtype!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
        self._rng = rng
        self._backend = _choice(backend, name="backend", choices=BACKENDS)
        self._device = _choice(device, name="device", choices=DEVICES)
        if self._device == "cuda" and self._backend != "torch":
            raise ValueError(f"device='cuda' needs backend='torch', got backend={backend!r}")

        self._m, self._d = prior.shape
        md = self._m * self._d
        self._log_scale = -1.0 / (2.0 * self._sigma**2)
        self._noise_ratio = (self._chi_noise / self._sigma) ** 2
        self._prior_std_flat = np.ascontiguousarray(prior.std, dtype=np.float64).reshape(md)
        self._floor_flat = self._min_jitter_relative * self._prior_std_flat
        self._estimate = np.empty(md)
        self._std = np.empty(md)
        # Per-motor weighting: each row's weighted covariance and the floor
        # variance on the diagonal of its kernel (none for the paper's jitter).
        self._cov = np.zeros((self._m, self._d, self._d))
        self._floor_variance = np.zeros((self._m, self._d, self._d))
        if self._jitter != "paper":
            diagonal = np.arange(self._d)
            self._floor_variance[:, diagonal, diagonal] = (
                self._floor_flat.reshape(self._m, self._d) ** 2)
        # The cloud and what updates it live in the backend (one module each).
        options = dict(
            n_particles=self._n, dtype=self._dtype, weighting=self._weighting,
            likelihood=self._likelihood, jitter=self._jitter, scheme=self._scheme,
            log_scale=self._log_scale, shrink=self._shrink, jitter_factor=self._jitter_factor,
            noise_ratio=self._noise_ratio, floor=self._floor_flat,
            floor_variance=self._floor_variance)
        if self._backend == "numba":
            from ijpf_drake.core._numba_backend import NumbaCloud

            self._cloud = NumbaCloud(shape=prior.shape, **options)
        elif self._backend == "torch":
            from ijpf_drake.core._torch_backend import TorchCloud

            self._cloud = TorchCloud(prior=prior, device=self._device, **options)
        else:
            from ijpf_drake.core._numpy_backend import NumpyCloud

            self._cloud = NumpyCloud(shape=prior.shape, **options)
        self._initialise()

    # ------------------------------------------------------------------ state

    def _initialise(self) -> None:
        self._iterations = 0
        self._below = 0
        self._last = None
        if self._backend == "torch":
            # The torch generator is seeded from rng; the cloud is drawn on the device.
            self._estimate[:], self._std[:] = self._cloud.initialise(self._rng)
            return
        draws = self._prior.sample(self._n, self._rng, dtype=self._dtype)
        flat = draws.reshape(self._n, self._m * self._d)
        self._cloud.load(draws)
        self._estimate[:] = flat.mean(axis=0, dtype=np.float64)
        self._std[:] = flat.std(axis=0, dtype=np.float64)
        # The numba kernels' random numbers are counter-based: update t uses
        # the stream keys 2 t and 2 t + 1 after this one (hashed in the kernels).
        self._stream = int(self._rng.integers(0, 2**62))

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Draw fresh initial particles and forget every update.

        ``rng``, if given, replaces the filter's generator (for a reproducible
        restart); otherwise the current generator goes on.
        """
        if rng is not None:
            if not isinstance(rng, np.random.Generator):
                raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
            self._rng = rng
        self._initialise()

    @property
    def prior(self) -> InverseJacobianPrior:
        """The prior the particles were drawn from."""
        return self._prior

    @property
    def n_particles(self) -> int:
        """N."""
        return self._n

    @property
    def shape(self) -> tuple[int, int]:
        """``(m, d)`` of a particle."""
        return (self._m, self._d)

    @property
    def sigma(self) -> float:
        """``sigma`` of Eq. 8 (rad)."""
        return self._sigma

    @property
    def chi_noise(self) -> np.ndarray:
        """The std of the POM-delta noise per entry of ``chi_delta`` (``(d,)``)."""
        return self._chi_noise.copy()

    @property
    def epsilon(self) -> float:
        """The convergence threshold in use."""
        return self._epsilon

    @property
    def likelihood(self) -> str:
        """The likelihood name."""
        return self._likelihood

    @property
    def jitter(self) -> str:
        """The jitter mode."""
        return self._jitter

    @property
    def resampling(self) -> str:
        """The resampling scheme name."""
        return self._scheme

    @property
    def weighting(self) -> str:
        """The weighting name (``"per_motor"`` or ``"joint"``)."""
        return self._weighting

    @property
    def backend(self) -> str:
        """The backend name."""
        return self._backend

    @property
    def device(self) -> str:
        """Where the cloud lives: ``"cpu"`` (numba, NumPy), or the torch backend's
        device (``"cpu"``, ``"cuda:0"``)."""
        return self._cloud.device if self._backend == "torch" else "cpu"

    @property
    def dtype(self) -> np.dtype:
        """The particle storage dtype."""
        return self._dtype

    @property
    def particles(self) -> np.ndarray:
        """The current cloud, a read-only ``(N, m, d)`` view (no copy; for the
        torch backend a copy on the host)."""
        view = self._cloud.particles()
        view.flags.writeable = False
        return view

    @property
    def weights(self) -> np.ndarray:
        """Normalised weights of :attr:`particles`: ``1/N`` each.

        Every update ends by resampling, so the current cloud is equally
        weighted; the weights of the cloud an update weighed enter
        :meth:`estimate` and the :class:`FilterUpdate` record.
        """
        weights = np.full(self._n, 1.0 / self._n)
        weights.flags.writeable = False
        return weights

    @property
    def iterations(self) -> int:
        """Updates done since construction or the last :meth:`reset`."""
        return self._iterations

    @property
    def converged(self) -> bool:
        """Eq. 9: the spread was below ``epsilon`` for ``patience`` consecutive updates."""
        return self._below >= self._patience

    @property
    def last_update(self) -> FilterUpdate | None:
        """The record of the latest update (``None`` before the first)."""
        return self._last

    def estimate(self) -> np.ndarray:
        """The weighted average of the particles, a new ``(m, d)`` float64 array."""
        return self._estimate.reshape(self._m, self._d).copy()

    def spread_std(self) -> np.ndarray:
        """The weighted per-entry std of the last weighed cloud, ``(m, d)`` float64."""
        return self._std.reshape(self._m, self._d).copy()

    # ----------------------------------------------------------------- update

    def update(self, u, chi_delta) -> FilterUpdate:
        """One iteration of Algorithm 1 with move ``u`` (m,) and POM delta ``chi_delta`` (d,).

        Returns:
            A :class:`FilterUpdate` record.

        Raises:
            ValueError: wrong shapes or non-finite values.
        """
        u, chi = check_move(u, chi_delta, prior=self._prior)
        previous = self._estimate.reshape(self._m, self._d)
        residual = u - previous @ chi
        prediction_error = math.sqrt(float(residual @ residual))
        if self._backend == "torch":
            ess, mean_error, prediction_std = self._update_torch(u, chi)
        elif self._backend == "numba":
            ess, mean_error, prediction_std = self._cloud.update(
                u, chi, self._rng, seed=self._stream + 2 * self._iterations,
                estimate=self._estimate, std=self._std, cov=self._cov)
        else:
            ess, mean_error, prediction_std = self._cloud.update(
                u, chi, self._rng, estimate=self._estimate, std=self._std, cov=self._cov)
        if self._jitter == "paper":
            spread = float(np.linalg.norm(self._std))
        else:
            move = math.sqrt(float(u @ u))
            spread = prediction_std / move if move > 0.0 else math.inf
        # An update counts towards convergence only if it could show agreement:
        # outside the paper's mode, a cloud whose weight sits on one particle
        # (ESS < 2) has a weighted spread of zero by construction, and a POM that
        # did not move (chi_delta = 0) makes every particle predict the same zero.
        informative = self._jitter == "paper" or (ess >= 2.0 and bool(chi.any()))
        self._below = self._below + 1 if (spread < self._epsilon and informative) else 0
        self._iterations += 1
        record = FilterUpdate(
            iteration=self._iterations,
            effective_sample_size=float(min(max(ess, 1.0), self._n)),
            spread=spread,
            prediction_error=prediction_error,
            mean_particle_error=float(mean_error),
            converged=self.converged,
        )
        self._last = record
        return record

    def _update_torch(self, u: np.ndarray, chi: np.ndarray) -> tuple[float, float, float]:
        stats = self._cloud.update(u, chi, self._rng)
        md = self._m * self._d
        self._estimate[:] = stats[3:3 + md]
        self._std[:] = stats[3 + md:3 + 2 * md]
        if self._weighting == "per_motor":
            self._cov[...] = stats[3 + 2 * md:].reshape(self._m, self._d, self._d)
        return float(stats[0]), float(stats[1]), float(stats[2])


def check_move(u, chi_delta, *, prior: InverseJacobianPrior) -> tuple[np.ndarray, np.ndarray]:
    """``u`` (m,) and ``chi_delta`` (d,) as float64 arrays, checked against ``prior``'s shape.

    Raises:
        ValueError: a wrong shape or a non-finite value (the message shows it).
    """
    m, d = prior.shape
    u = np.asarray(u, dtype=np.float64)
    chi = np.asarray(chi_delta, dtype=np.float64)
    if u.shape != (m,):
        raise ValueError(
            f"u must have shape ({m},) (one move per motor of the prior), "
            f"got shape {u.shape!r}"
        )
    if chi.shape != (d,):
        raise ValueError(
            f"chi_delta must have shape ({d},) (the prior's task space "
            f"{prior.task_space!r}), got shape {chi.shape!r}"
        )
    if not (np.isfinite(u).all() and np.isfinite(chi).all()):
        raise ValueError(
            f"u and chi_delta must be finite, got u={u.tolist()!r}, "
            f"chi_delta={chi.tolist()!r}"
        )
    return u, chi


def _chi_noise(value, d: int) -> np.ndarray:
    try:
        noise = np.broadcast_to(np.asarray(value, dtype=np.float64), (d,)).copy()
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"chi_noise must be a number or {d} numbers (one per entry of chi_delta), "
            f"got {value!r}") from error
    if not (np.isfinite(noise).all() and (noise >= 0.0).all()):
        raise ValueError(f"chi_noise must be finite and >= 0, got {value!r}")
    return noise


def _resampling_scheme(name) -> str:
    return resampling.check_scheme(name)
