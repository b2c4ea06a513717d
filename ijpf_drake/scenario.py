"""Typed scenario configuration, loaded from YAML with ``pydrake.common.yaml``.

One :class:`Scenario` holds everything a run needs; the YAML schema *is* the
dataclasses below (unknown keys are errors). Files in ``diagrams/`` hold named
scenarios as top-level keys::

    write_I_cylinder_truth:
      random_seed: 1
      station: !SimulationStation {object_name: yellow_cylinder}
      pom: !GroundTruthPom {position_noise: 5.0e-5}
      path: {name: letter_I, size: 0.01}

Load one with :func:`LoadScenario` (``scenario_text`` merges YAML overrides on
top, as Drake's hardware_sim example does)::

    from ijpf_drake.scenario import LoadScenario
    scenario = LoadScenario(filename="diagrams/simulation.yaml",
                            scenario_name="write_I_cylinder_truth",
                            scenario_text="{filter: {n_particles: 2000}}")

The station is a tagged union, as Drake's driver unions are: ``station:
!SimulationStation {...}`` (the simulated Model O; its fields are
:class:`~ijpf_drake.sim.HandSimulationConfig`'s) or ``station:
!HardwareStation {dynamixel: {...}, camera: {...}}`` (the real hand). The
scenario alone decides which one :func:`~ijpf_drake.station.MakeHandStation`
builds. A mapping without a tag (as in JSON overrides,
``{"station": {"object_name": "blue_oval"}}``) is a ``!SimulationStation``.

Units are SI: metres, radians, seconds. ``station.object_name`` is a
catalogue object or the path of an object file (your own object; the format
is in :mod:`ijpf_drake.sim.objects`), relative to the working directory.
"""


import dataclasses
import os
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from ijpf_drake.hardware.camera import UsbCameraConfig
from ijpf_drake.hardware.dynamixel_bus import DynamixelConfig
from ijpf_drake.sim import HandSimulationConfig
from ijpf_drake.sim.disturbances import Push, SpringChange


@dataclasses.dataclass
class FilterConfig:
    """Options of the self-identification filter (``core/filters.py``).

    ``variant`` picks the filter: ``"tempered"`` (the default,
    ``core/tempered_filter.py``: tempered resample-move on the forward model
    with the POM noise, learnt noise scales, a defensive prior and the shared
    convergence test at ``tolerance``; with returning exploratory moves and
    the filter refining and re-identifying during control, the defaults of
    :class:`ExplorationConfig` and :class:`ControllerConfig`, it wrote 39 of
    the writing experiment's 40 runs whole (the 40th all but one waypoint),
    against 34 of 40 for the classic filter on the paper's walk of 0.02 rad
    moves: docs/results/writing.md,
    README's results), ``"classic"`` (Algorithm 1's filter with the
    options below, one weight per particle and the roughened jitter; the
    default until December 2026) or ``"paper"`` (Algorithm 1 as printed). An
    option that the variant does not take must stay at its default (the
    Diagram refuses it otherwise).
    """

    variant: str = "tempered"
    n_particles: int = 10_000
    # The motors' noise in the likelihood (rad): what a move's motor
    # displacement may differ from the one commanded, i.e. the plant's
    # unrepeatability along the directions the hand moves the POM in. None:
    # TEMPERED_SIGMA (8 mrad) for "tempered" and DEFAULT_SIGMA (2 mrad) for
    # the others (resolved_sigma). The simulated hand's moves out and back
    # differ by up to half a move (stiction in the tendons and pads), which
    # 2 mrad calls impossible: the predictive check then failed for 15 or
    # more updates on seed 3 of the writing experiment (TEMPERED_SIGMA has
    # the numbers).
    sigma: float | None = None
    # The std (m; rad for rotation entries) of the noise on each entry of a
    # POM delta, propagated through every particle into its likelihood.
    # None: derived from the POM source (its per-sample noise, or
    # CAMERA_POM_NOISE for the camera) and exploration.average_samples,
    # sqrt(2 / k) times one sample's, for "tempered"; 0 (Eq. 8 as printed)
    # for "classic". 0 turns it off.
    chi_noise: float | None = None
    # "tempered": the ESS each tempering stage keeps (over N), Metropolis
    # steps per resampling, the defensive prior mixture (weight and std of
    # its wide part), and the shared convergence test (relative motion
    # spread tolerance, predictive-check quantile; patience below). At a
    # tolerance of 0.1 the posterior stays wider than that after 40 moves of
    # 0.02 rad on the simulated hand; 0.5 hands over after 5 to 11 updates
    # with the default moves and sigma (docs/results/writing.md). At 1.0 it
    # handed over after 6.31 updates on seeds 0 and 1 (sigma 2 mrad), but 2
    # of their 16 runs stopped short (ijpf experiment writing --seeds 2
    # --scenario_text '{filter: {tolerance: 1.0, sigma: 0.002}}'). The
    # predictive check's quantile is 0.999 (the chi-square bound of a window
    # of 3 position updates 27.9 instead of 21.7): the simulated hand's moves
    # back undo only part of some moves out, and at 0.99 the check failed on
    # such moves for a few more updates. On the writing
    # experiment's 5 seeds (ijpf experiment writing --seeds 5 --scenario_text
    # '{filter: {quantile: Q}}'): at 0.999 7.33 ± 1.65 updates (5 to 11),
    # 39 of 40 whole, 1269 of 1270 waypoints, Table II at or below the
    # paper's in 18 of 24; at 0.99 7.68 ± 2.16 (5 to 14) and the same 39, 1269
    # and 18 (git tag quantile-0.99).
    ess_fraction: float = 0.5
    move_steps: int = 3
    defensive_fraction: float = 0.1
    defensive_scale: float = 5.0
    tolerance: float = 0.5
    quantile: float = 0.999
    patience: int = 3
    # "classic" and "paper": None is the filter's default for the jitter
    # mode (9e-15, the paper's, for jitter "paper"; a relative spread for
    # "roughened").
    epsilon: float | None = None
    resampling: str = "stratified"
    dtype: str = "float32"
    # "numba" (fused CPU kernels), "numpy" or "torch" (PyTorch, the "gpu" extra:
    # pip install -e ".[gpu]"), and where the torch backend keeps the particles:
    # "auto" (a CUDA device where PyTorch sees one, else the CPU), "cpu" or "cuda".
    backend: str = "numba"
    device: str = "auto"
    # "classic" only.
    likelihood: str = "gaussian"
    jitter: str = "roughened"
    min_jitter_relative: float = 1e-3
    # "joint": one weight per particle, Algorithm 1 as printed; "per_motor":
    # each motor's row weighed and resampled on its own.
    weighting: str = "joint"


TEMPERED_SIGMA = 0.008
"""``filter.sigma`` of the tempered filter where the scenario leaves it out (rad).

The writing experiment's 5 seeds (``ijpf experiment writing --seeds 5 --scenario_text
'{filter: {sigma: S}}'``, 40 runs each): at 2 mrad (the default before) 40 whole, 1270
of 1270 waypoints, 10.60 +/- 6.16 updates to converge (95th percentile 25: the
predictive check failed for 15 or more updates on five grasps of seed 3); at 8 mrad 39
whole, 1269 of 1270 (the small heart of seed 0 left one waypoint 0.40 mm away, 0.1 mm
outside the tolerance), 7.68 +/- 2.16 updates (95th percentile 12); at 12 mrad 39
whole, 1265 of 1270 (the brush of seed 4 five waypoints short after five
re-identifications), 7.48 +/- 1.66 (95th percentile 10). docs/results/writing.md is
the 8 mrad run."""


def resolved_sigma(config: "FilterConfig") -> float:
    """``config.sigma``, or where it is None the default of its variant:
    :data:`TEMPERED_SIGMA` for ``"tempered"``, ``core.estimators.DEFAULT_SIGMA``
    (2 mrad, the one Algorithm 1's filters were tuned at) for the others. The
    baseline estimators take the same value, so all are compared on one model."""
    from ijpf_drake.core.estimators import DEFAULT_SIGMA

    if config.sigma is not None:
        return float(config.sigma)
    return TEMPERED_SIGMA if config.variant == "tempered" else DEFAULT_SIGMA


CAMERA_POM_NOISE = (5e-5, 1e-3)
"""Per-sample noise of an AprilTag POM (m, rad) when ``filter.chi_noise`` is derived."""


@dataclasses.dataclass
class EstimatorConfig:
    """Which estimator identifies the inverse Jacobian.

    ``name`` is ``"particle_filter"`` (the paper's; options in ``filter``) or a
    baseline of ``core/estimators.py`` (``"broyden"``, ``"rls"``, ``"kalman"``)
    whose keyword arguments are ``options``.
    """

    name: str = "particle_filter"
    options: dict[str, int | float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class ExplorationConfig:
    """The self-identification state machine (``systems/particle_filter.py``)."""

    # The largest exploratory move per motor (rad). 0.06, three times the
    # paper's 0.02 and about one control step (controller.max_step, 0.05): a
    # move of 0.02 rad shifts the simulated POM across the fingers by about
    # as much as its noise. On the writing experiment's seeds 0 and 1 (16
    # runs, ijpf experiment writing --seeds 2 --scenario_text '{exploration:
    # {amplitude: A}}'): 10.00 updates to converge at 0.04 and 8.25 at 0.06,
    # every run whole; on its 5 seeds 10.60 ± 6.16 at 0.06, 40 of 40 whole,
    # against 11.72 ± 4.09 and 39 of 40 at 0.02 (git tag paper-moves), both
    # with filter.sigma 2 mrad, the default then. Walking (pattern: walk) at
    # 0.06 and sigma 2 mrad: 12.94 updates on seeds 0 and 1 and the brush of
    # seed 1 never converged (15 of 16 whole); "information" moves with
    # returns: 3 of the first 4 runs stopped short (the screen was stopped
    # there).
    amplitude: float = 0.06
    max_excursion: float = 0.08
    period: float = 0.01
    dwell: float = 0.25
    settle_threshold: float = 2e-5
    max_wait: float = 1.0
    max_iterations: int = 40
    # POM samples averaged for each pose the filter sees (1: the paper's
    # one). An exploratory move shifts the simulated POM across the fingers
    # and along the palm normal by about as much as 0.05 mm of noise on
    # single samples, and the filter then settles on whichever particle fits
    # that noise (the yellow cylinder's letter I, seed 1, was dropped with 1
    # sample and written with 10, at tag hand-2ms); 30 (a second of a 30 Hz
    # camera) is what the tempered filter was measured with.
    average_samples: int = 30
    # How each exploratory move is chosen (core/exploration.py): "random"
    # (the paper's, uniform within the amplitude), "information" (of
    # `candidates` moves at full amplitude, the one with the largest expected
    # information gain for the estimator's posterior; needs an estimator with
    # row_covariance() and noise_variance()) or "orthogonal" (each block of
    # one move per motor in orthogonal random directions, the largest
    # component at the amplitude). On the writing experiment's 5 seeds
    # (ijpf experiment writing --seeds 5 --scenario_text '{exploration:
    # {strategy: orthogonal}}'): 40 of 40 whole, 1270 of 1270 waypoints,
    # Table II at or below the paper's in 20 of 24, but 9.28 ± 3.89 updates
    # (95th percentile 15.2: the brush took 11 to 25, its first move back
    # undoing a third of its move out), against random's 39 of 40, 18 of 24 and
    # 7.68 ± 2.16 (12); with amplitude 0.045 as well 39 of 40 (the cuboid's
    # A of seed 1 17 of 19), 18 of 24 and 7.72 ± 2.01 (11). Random stays the
    # default: fewer updates, the headline the paper measures.
    strategy: str = "random"
    candidates: int = 32
    # Where each move starts (core/exploration.py PATTERNS): "return" (the
    # default: a move out from the initial goals, then the move back, both
    # shown to the filter, so every update counts one), "cycle" (one vertex
    # per motor about the initial goals, then back) or "walk" (the paper's:
    # from where the last move left the motors). "cycle" on seeds 0 and 1
    # (16 runs, --seeds 2 --scenario_text '{exploration: {pattern: cycle}}'):
    # 8.38 ± 3.18 updates, 15 of 16 whole (the hexagon's R of seed 1 16 of
    # 22), against return's 8.44 and 15 of 16: the spread falls sooner, but
    # the moves between vertices fail the predictive check.
    pattern: str = "return"


@dataclasses.dataclass
class ReidentificationConfig:
    """When and how the controller re-identifies a grasp that changed (``systems/controller.py``).

    ``after`` (0 is off; None, the default, is 2 when the controller refines
    with the identifying filter, ``refine: particle_filter``, and 0 otherwise:
    :func:`ResolveControllerConfig`) the number of control steps in a row the
    estimate fails (a POM move that the innovation gate ``refine_max_innovation``
    leaves out, an error to the waypoint that grew by more than ``tolerance``,
    or, with ``quantile`` below 1, a POM move whose posterior-predictive
    statistic exceeds that quantile of chi-square with d degrees of freedom)
    before the controller holds the path and re-explores; it needs
    ``controller.refine: particle_filter``. The predictive check is off by
    default (``quantile`` 1): on the simulated hand a control step's POM move
    misses the identified estimate's prediction by 50 to 180 % of the
    predicted move with no change of the grasp, so it fires on every few
    steps. ``broaden``
    the factor in (0, 1] the posterior's evidence is discounted by when it
    starts (the filter's ``forget``); ``moves`` exploratory moves (an even
    number: each move out, chosen by expected information gain within
    ``amplitude`` rad per motor and the motor limits, is followed by the move
    back), one per control period, each pose the mean of ``samples`` POM
    samples (10: a third of a second of a 30 Hz camera); control then resumes
    at the waypoint it was on. ``max_count`` bounds the re-identifications of
    one run.
    """

    after: int | None = None
    quantile: float = 1.0
    broaden: float = 0.3
    moves: int = 6
    amplitude: float = 0.03
    max_count: int = 5
    samples: int = 10


@dataclasses.dataclass
class ControllerConfig:
    """The inverse-Jacobian controller (``systems/controller.py``).

    ``tolerance`` is the waypoint radius (m): 0.3 mm by default, tighter than
    the paper's 1 mm, which the simulated hand reaches in a few steps; with
    ``relaxed_tolerance`` set (m; ``.nan``, the default, never relaxes) a
    waypoint not within ``tolerance`` after ``relaxed_after`` steps is
    reached within it (the paper's 1 mm: ``1.0e-3``), and counted as relaxed
    in the summary (``waypoints_relaxed``);
    ``max_step`` the largest motor move of one step (rad); ``max_error`` the
    distance (m) from the current waypoint beyond which control stops with a
    fault and holds the motors (an object that slipped or dropped);
    ``at_limit`` what a step does with a motor that would pass its limit:
    ``"redistribute"`` (the other motors take over, least squares on the
    estimate's forward Jacobian) or ``"clip"`` (the goal is only clipped);
    ``refine``: every control step refines the estimate from the move it
    made (``systems/controller.py``); None, the default, is
    ``"particle_filter"`` (the identifying filter keeps folding in the control
    steps) where the scenario identifies with the tempered particle filter and
    ``"rls"`` otherwise (:func:`ResolveControllerConfig`); with
    ``refine_options`` the estimator's keyword arguments, over the defaults
    of ``REFINE_DEFAULTS`` there (for ``"rls"``: forgetting 0.9;
    ``initial_covariance`` 1 rad^-2, so the first steps barely move the
    identified estimate; ``max_covariance`` 10 rad^-2, against windup and for
    a memory of about 20 steps), ``refine_min_move`` (m) the smallest POM move it
    uses and ``refine_max_innovation`` (m) the largest gap between a move and
    its prediction it accepts (1 mm: a slip or contact change is left out;
    ``.inf``: no gate). ``refine: none`` keeps the identified estimate, the
    paper's Algorithm 2; ``"kalman"`` and ``"broyden"`` are the other
    choices. ``min_tension`` (rad; 0, the default, is off) keeps every
    tendon pulling: a motor whose following error (goal minus measured
    angle, the servo's lag under the tendon's load) is below it is not
    loosened in that step, and the other motors take over (counted as
    ``tension_holds``). The simulated fingers lag 24 mrad in a settled grasp
    (the thumb about 48). On the
    real hand the lag depends on the servos' gains. ``damping`` (m/rad; 0,
    the default, is the paper's ``J+``) steps with the damped least-squares
    inverse (``damped_inverse_jacobian`` in ``core/control.py``): a
    direction the hand moves the POM along by less than ``damping`` per rad
    gets a smaller gain. ``reidentify`` (:class:`ReidentificationConfig`; on
    with ``refine: particle_filter``) holds the path and re-explores when the
    estimate keeps failing to predict the control steps' POM moves.
    Write YAML exponents with a sign (``1.0e+1``): YAML 1.1 reads ``1.0e1``
    as a string.
    """

    tolerance: float = 3e-4
    relaxed_tolerance: float = float("nan")
    relaxed_after: int = 30
    # Many of the writing experiment's control steps are cut to max_step
    # (saturated_steps in summary.json). At 0.1 (seeds 0 and 1, --seeds 2
    # --scenario_text '{controller: {max_step: 0.1}}') 3 of the first 12 runs
    # stopped short (the hearts: two pushed past max_error, one 2 waypoints
    # short, each after 5 re-identifications); the screen was stopped there.
    max_step: float = 0.05
    period: float = 0.3
    max_steps_per_waypoint: int = 30
    max_error: float = 0.02
    at_limit: str = "redistribute"
    refine: str | None = None
    refine_options: dict[str, int | float] = dataclasses.field(default_factory=dict)
    refine_min_move: float = 0.0
    refine_max_innovation: float = 1e-3
    min_tension: float = 0.0
    damping: float = 0.0
    reidentify: ReidentificationConfig = dataclasses.field(
        default_factory=ReidentificationConfig)


@dataclasses.dataclass
class GroundTruthPom:
    """POM from the simulation's true tag pose plus Gaussian noise."""

    position_noise: float = 5e-5
    rotation_noise: float = 1e-3
    period: float = 1.0 / 30.0
    hidden_intervals: list[list[float]] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class CameraPom:
    """POM from AprilTag detection in the palm camera image."""

    family: str = "tag36h11"
    period: float = 1.0 / 30.0
    quad_decimate: float = 1.0
    threads: int = 1
    tag_id: int = -1  # -1: the id of the simulated object's tag (required on hardware)
    tag_size: float = 0.0  # 0: the simulated object's tag size (required on hardware)


@dataclasses.dataclass
class PathConfig:
    """The path written by the POM (``core/paths.py``)."""

    name: str = "letter_I"
    size: float = 0.01
    spacing: float = 0.002
    plane: str = "xy"
    offset: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # "centre": the path's bounding box is centred on the POM where control
    # starts (the grasp has to move at most half the path's extent either
    # way); "start": the path starts there.
    anchor: str = "centre"


@dataclasses.dataclass
class SimulationStation(HandSimulationConfig):
    """The simulated Model O hand and its grasp: ``station: !SimulationStation {...}``.

    Its fields are :class:`~ijpf_drake.sim.HandSimulationConfig`'s (the object,
    the plant's step and contact model, the grasp), so a ``SimulationStation``
    is what :func:`~ijpf_drake.sim.AddModelOScene` and
    :func:`~ijpf_drake.sim.AcquireGrasp` take.
    """


@dataclasses.dataclass
class HardwareStation:
    """The real hand: Dynamixel bus and USB palm camera (``station: !HardwareStation {...}``)."""

    dynamixel: DynamixelConfig = dataclasses.field(default_factory=DynamixelConfig)
    camera: UsbCameraConfig = dataclasses.field(default_factory=UsbCameraConfig)


@dataclasses.dataclass
class Scenario:
    """Everything one run of the Diagram needs."""

    random_seed: int = 0
    # The simulated Model O (the default) or the real hand; see the module docstring.
    station: SimulationStation | HardwareStation = dataclasses.field(
        default_factory=SimulationStation)
    # The prior over inverse Jacobians (.npz of core/prior.py); package:// or a path.
    prior_file: str = "package://ijpf_drake/priors/model_o_position.npz"
    task_space: str = "position"
    filter: FilterConfig = dataclasses.field(default_factory=FilterConfig)
    estimator: EstimatorConfig = dataclasses.field(default_factory=EstimatorConfig)
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    pom: GroundTruthPom | CameraPom = dataclasses.field(
        default_factory=GroundTruthPom)
    path: PathConfig = dataclasses.field(default_factory=PathConfig)
    simulator_config: SimulatorConfig = dataclasses.field(
        default_factory=lambda: SimulatorConfig(target_realtime_rate=0.0,
                                                publish_every_time_step=False))
    # Longest simulated time of a run (s); the run also stops when the path is done.
    duration: float = 150.0
    # Grasp changes in the middle of the path (simulation only; sim/disturbances.py):
    # !SpringChange {after_waypoints, finger, factor}, !Push {after_waypoints, force, duration}.
    disturbances: list[SpringChange | Push] = dataclasses.field(default_factory=list)


def station_name(scenario: Scenario) -> str:
    """``"simulation"`` or ``"hardware"``: which station ``scenario.station`` is (the
    name summaries and reports use)."""
    if isinstance(scenario.station, HardwareStation):
        return "hardware"
    if isinstance(scenario.station, SimulationStation):
        return "simulation"
    raise ValueError(f"scenario.station must be a SimulationStation or a HardwareStation, "
                     f"got {scenario.station!r}")


def filter_options(config: FilterConfig, *, derived_chi_noise=None) -> dict:
    """The keyword options of ``core.filters.make_filter`` for ``config``, with its
    ``variant``: the options that variant takes, ``dtype`` as a NumPy type, and
    ``chi_noise`` where it is None: ``derived_chi_noise`` (the POM source's, see
    :func:`derived_chi_noise`) for ``"tempered"``, 0 (Eq. 8 as printed) for the others.

    This is the one place where a :class:`FilterConfig` becomes the core filter's
    arguments (the self-identification system and the experiments that rebuild its
    filter call it).

    Raises:
        ValueError: an unknown variant, a bad dtype, an option set away from its
            default that the variant does not take (the message names it), or a
            ``"tempered"`` filter with neither ``chi_noise`` nor ``derived_chi_noise``.
    """
    import numpy as np

    from ijpf_drake.core.filters import VARIANT_OPTIONS, check_variant

    variant = check_variant(config.variant)
    values = dataclasses.asdict(config)
    defaults = dataclasses.asdict(FilterConfig())
    taken = VARIANT_OPTIONS[variant]
    ignored = sorted(name for name, value in values.items()
                     if name != "variant" and name not in taken and value != defaults[name])
    if ignored:
        raise ValueError(f"filter options {ignored!r} do not apply to filter.variant "
                         f"{variant!r} (it takes {list(taken)!r})")
    options = {name: values[name] for name in taken if name in values}
    if "sigma" in options:
        options["sigma"] = resolved_sigma(config)
    if "dtype" in options:
        dtype = {"float32": np.float32, "float64": np.float64}.get(config.dtype)
        if dtype is None:
            raise ValueError(f"filter.dtype must be 'float32' or 'float64', got {config.dtype!r}")
        options["dtype"] = dtype
    if "chi_noise" in options and options["chi_noise"] is None:
        if variant != "tempered":
            options["chi_noise"] = 0.0
        elif derived_chi_noise is None:
            raise ValueError("filter.variant 'tempered' needs filter.chi_noise or the "
                             "chi_noise derived from the POM source; got neither")
        else:
            options["chi_noise"] = derived_chi_noise
    return {"variant": variant, **options}


def baseline_estimator_options(config: FilterConfig, *, options: dict | None = None,
                               derived_chi_noise=None) -> dict:
    """The keyword arguments of a baseline estimator of ``core/estimators.py``: the
    filter's noise model (``sigma``; ``chi_noise``, or where it is None
    ``derived_chi_noise``, or 0 without one), so that every estimator is compared on
    the same model, with ``options`` (``estimator.options``) on top."""
    chi_noise = config.chi_noise
    if chi_noise is None:
        chi_noise = 0.0 if derived_chi_noise is None else derived_chi_noise
    return {"sigma": resolved_sigma(config), "chi_noise": chi_noise, **dict(options or {})}


def derived_chi_noise(scenario: Scenario, *, average_samples: int | None = None):
    """The std of a POM delta's noise per entry: ``sqrt(2 / k)`` times one POM sample's
    (``k`` = ``average_samples``, by default ``exploration.average_samples``), 3 numbers
    (position) or 6 (pose)."""
    import math

    if isinstance(scenario.pom, GroundTruthPom):
        position, rotation = scenario.pom.position_noise, scenario.pom.rotation_noise
    else:
        position, rotation = CAMERA_POM_NOISE
    samples = scenario.exploration.average_samples if average_samples is None else average_samples
    factor = math.sqrt(2.0 / samples)
    values = [factor * position] * 3
    if scenario.task_space == "pose":
        values += [factor * rotation] * 3
    return values


#: Failed control steps in a row before re-identification, where it is on by default.
DEFAULT_REIDENTIFY_AFTER = 2


def ResolveControllerConfig(config: ControllerConfig, *,
                            tempered_filter: bool) -> ControllerConfig:
    """``config`` with its derived defaults filled in: ``refine`` None is
    ``"particle_filter"`` when the run identifies with the tempered particle
    filter (``tempered_filter``; it can forget and keep learning along the
    path) and ``"rls"`` otherwise; ``reidentify.after`` None is
    :data:`DEFAULT_REIDENTIFY_AFTER` with ``refine: particle_filter`` and 0
    (off) otherwise. Values given are kept."""
    refine = config.refine
    if refine is None:
        refine = "particle_filter" if tempered_filter else "rls"
    after = config.reidentify.after
    if after is None:
        after = DEFAULT_REIDENTIFY_AFTER if refine == "particle_filter" else 0
    return dataclasses.replace(config, refine=refine,
                               reidentify=dataclasses.replace(config.reidentify, after=after))


def ResolvedControllerConfig(scenario: Scenario) -> ControllerConfig:
    """:func:`ResolveControllerConfig` of ``scenario.controller`` for the scenario's
    own identifying estimator."""
    tempered = (scenario.estimator.name == "particle_filter"
                and scenario.filter.variant == "tempered")
    return ResolveControllerConfig(scenario.controller, tempered_filter=tempered)


def LoadScenario(*, filename: "str | os.PathLike | None" = None,
                 scenario_name: "str | None" = None, scenario_text: str = "{}") -> Scenario:
    """Loads a :class:`Scenario` from a file (one named scenario of it) plus overrides.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the scenario name is not in the file (the known names are
            listed), the YAML does not match the schema, or the scenario is not
            valid (:func:`ValidateScenario`).
    """
    result = Scenario()
    if filename is not None:
        path = Path(filename)
        if not path.is_file():
            raise FileNotFoundError(f"scenario file {str(path)!r} does not exist")
        if scenario_name is None:
            names = scenario_names(path)
            if len(names) != 1:
                raise ValueError(
                    f"{str(path)!r} holds scenarios {names!r}: choose one with scenario_name")
            scenario_name = names[0]
        names = scenario_names(path)
        if scenario_name not in names:
            raise ValueError(
                f"scenario {scenario_name!r} is not in {str(path)!r}; it holds {names!r}")
        _check_station_keys(_scenario_data(path, scenario_name),
                            f"scenario {scenario_name!r} in {str(path)!r}")
        try:
            result = yaml_load_typed(schema=Scenario, filename=str(path),
                                     child_name=scenario_name, defaults=result)
        except Exception as error:
            raise ValueError(
                f"scenario {scenario_name!r} in {str(path)!r} does not match the schema: "
                f"{error}") from error
    return ValidateScenario(ApplyScenarioOverrides(result, scenario_text))


def ApplyScenarioOverrides(scenario: Scenario, scenario_text: str) -> Scenario:
    """``scenario`` with the YAML (or JSON) mapping ``scenario_text`` merged on top.

    Raises:
        ValueError: the overrides do not match the schema (the message shows them).
    """
    from pydrake.common.yaml import yaml_load

    try:
        data = yaml_load(data=scenario_text)
    except Exception as error:
        raise ValueError(f"scenario overrides {scenario_text!r} are not YAML: {error}") from error
    _check_station_keys(data, f"scenario overrides {scenario_text!r}")
    try:
        return yaml_load_typed(schema=Scenario, data=scenario_text, defaults=scenario)
    except Exception as error:
        raise ValueError(f"scenario overrides {scenario_text!r} do not match the schema: "
                         f"{error}") from error


def scenario_names(filename: "str | os.PathLike") -> list[str]:
    """The top-level scenario names of a YAML file, in file order.

    Raises:
        ValueError: the file is not YAML, or not a mapping of names to scenarios.
    """
    from pydrake.common.yaml import yaml_load

    try:
        data = yaml_load(filename=str(filename))
    except Exception as error:  # PyYAML's parser errors name the line and column
        raise ValueError(f"{str(filename)!r} is not valid YAML: {error}") from error
    if not isinstance(data, dict):
        raise ValueError(f"{str(filename)!r} must map scenario names to scenarios")
    return list(data.keys())


def _scenario_data(filename: Path, scenario_name: str):
    """The untyped YAML of one named scenario of ``filename``."""
    from pydrake.common.yaml import yaml_load

    return yaml_load(filename=str(filename)).get(scenario_name)


_OLD_STATION_KEYS = {
    "simulation": "station: !SimulationStation {...} (the same fields)",
    "hardware": "station: !HardwareStation {dynamixel: {...}, camera: {...}}",
}


def _check_station_keys(data, where: str) -> None:
    """Refuses the station keys of older scenarios, which would otherwise be misread.

    ``simulation:`` and ``hardware:`` sections and ``station: "hardware"`` (a
    string) were replaced by the ``station`` union; a scalar ``station`` would
    otherwise be taken as a ``SimulationStation``'s first field.
    """
    if not isinstance(data, dict):
        return
    for key, replacement in _OLD_STATION_KEYS.items():
        if key in data:
            raise ValueError(f"{where}: the {key!r} section is no longer read; "
                             f"write {replacement}")
    station = data.get("station")
    if station is not None and not isinstance(station, dict):
        raise ValueError(f"{where}: station must be !SimulationStation {{...}} or "
                         f"!HardwareStation {{...}}, got {station!r}")


def ValidateScenario(scenario: Scenario) -> Scenario:
    """Checks everything about ``scenario`` that is knowable before building or simulating
    it, and returns it; :func:`LoadScenario` calls it on every scenario it loads.

    It checks the choices (station type, task space, object (a catalogue name, or an object
    file that loads), path and every glyph of a
    ``text:`` path, estimator, filter variant and its options, weighting,
    resampling, backend, exploration strategy, controller refine and at_limit, POM
    source), the sizes and counts (positive path size and spacing, particle count,
    periods, iteration and step counts, tolerances, duration) and the simulation
    config (``sim.scene.CheckHandSimulationConfig``) and its disturbances
    (``sim.disturbances.CheckDisturbance``; none on the hardware station).

    Raises:
        ValueError: one line naming the field, the bad value and what is expected.
    """
    import math

    from ijpf_drake.core.estimators import ESTIMATORS
    from ijpf_drake.core.exploration import PATTERNS, STRATEGIES
    from ijpf_drake.core.filters import VARIANTS
    from ijpf_drake.core.particle_filter import BACKENDS, DEVICES, JITTERS, LIKELIHOODS, WEIGHTINGS
    from ijpf_drake.core.paths import make_path
    from ijpf_drake.core.resampling import SCHEMES
    from ijpf_drake.sim.disturbances import CheckDisturbance
    from ijpf_drake.sim.objects import get_object
    from ijpf_drake.sim.scene import CheckHandSimulationConfig
    from ijpf_drake.systems.controller import AT_LIMIT

    def choice(field: str, value, allowed) -> None:
        if not isinstance(value, str) or value not in allowed:
            raise ValueError(f"scenario {field} is {value!r}; expected one of {list(allowed)!r}")

    def positive(field: str, value, *, integer: bool = False, zero: bool = False) -> None:
        if integer:
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= (
                0 if zero else 1)
            expected = "an integer >= 0" if zero else "an integer >= 1"
        else:
            ok = isinstance(value, (int, float)) and math.isfinite(value) and (
                value >= 0 if zero else value > 0)
            expected = "a finite number >= 0" if zero else "a positive finite number"
        if not ok:
            raise ValueError(f"scenario {field} is {value!r}; expected {expected}")

    if not isinstance(scenario.station, (SimulationStation, HardwareStation)):
        raise ValueError(f"scenario station is {scenario.station!r}; expected "
                         "!SimulationStation {...} or !HardwareStation {...}")
    choice("task_space", scenario.task_space, ("position", "pose"))
    positive("duration", scenario.duration)
    if scenario.disturbances and not isinstance(scenario.station, SimulationStation):
        raise ValueError("scenario disturbances act on the simulated hand; a "
                         "!HardwareStation scenario takes none (remove them)")
    for index, disturbance in enumerate(scenario.disturbances):
        CheckDisturbance(disturbance, where=f"scenario disturbances[{index}]")
    if isinstance(scenario.station, SimulationStation):
        try:
            get_object(scenario.station.object_name)  # a catalogue name or an object file
        except (ValueError, OSError) as error:
            raise ValueError(f"scenario station.object_name: {error}") from None
        try:
            CheckHandSimulationConfig(scenario.station)
        except ValueError as error:
            raise ValueError(f"scenario station.{error}") from None

    path = scenario.path
    positive("path.size", path.size)
    positive("path.spacing", path.spacing)
    try:
        make_path(path.name, size=path.size, spacing=path.spacing, plane=path.plane,
                  offset=path.offset, anchor=path.anchor)
    except ValueError as error:
        raise ValueError(f"scenario path (name {path.name!r}): {error}") from None

    choice("estimator.name", scenario.estimator.name, ("particle_filter", *ESTIMATORS))
    config = scenario.filter
    choice("filter.variant", config.variant, VARIANTS)
    positive("filter.n_particles", config.n_particles, integer=True)
    if config.sigma is not None:
        positive("filter.sigma", config.sigma)
    choice("filter.weighting", config.weighting, WEIGHTINGS)
    choice("filter.resampling", config.resampling, tuple(SCHEMES))
    choice("filter.likelihood", config.likelihood, LIKELIHOODS)
    choice("filter.jitter", config.jitter, JITTERS)
    choice("filter.backend", config.backend, BACKENDS)
    choice("filter.device", config.device, DEVICES)
    choice("filter.dtype", config.dtype, ("float32", "float64"))

    exploration = scenario.exploration
    choice("exploration.strategy", exploration.strategy, STRATEGIES)
    choice("exploration.pattern", exploration.pattern, PATTERNS)
    positive("exploration.amplitude", exploration.amplitude)
    positive("exploration.period", exploration.period)
    positive("exploration.max_iterations", exploration.max_iterations, integer=True)
    positive("exploration.average_samples", exploration.average_samples, integer=True)
    positive("exploration.candidates", exploration.candidates, integer=True)

    controller = ResolvedControllerConfig(scenario)
    choice("controller.refine", controller.refine, ("none", *ESTIMATORS, "particle_filter"))
    choice("controller.at_limit", controller.at_limit, AT_LIMIT)
    positive("controller.tolerance", controller.tolerance)
    positive("controller.max_step", controller.max_step)
    positive("controller.period", controller.period)
    positive("controller.max_steps_per_waypoint", controller.max_steps_per_waypoint,
             integer=True)
    positive("controller.max_error", controller.max_error)
    positive("controller.min_tension", controller.min_tension, zero=True)
    positive("controller.damping", controller.damping, zero=True)
    if (exploration.strategy == "information" and scenario.estimator.name == "particle_filter"
            and scenario.filter.variant != "tempered"):
        raise ValueError(
            "scenario exploration.strategy 'information' chooses moves by the posterior's row "
            "covariance, which filter.variant "
            f"{scenario.filter.variant!r} does not have: use filter.variant 'tempered' (or "
            "estimator.name 'rls' or 'kalman')")
    if controller.refine == "particle_filter" and (
            scenario.estimator.name != "particle_filter" or scenario.filter.variant != "tempered"):
        raise ValueError(
            "scenario controller.refine 'particle_filter' keeps the identifying filter learning "
            "and needs one that can forget: estimator.name 'particle_filter' with "
            f"filter.variant 'tempered' (got estimator.name {scenario.estimator.name!r}, "
            f"filter.variant {scenario.filter.variant!r})")
    reidentify = controller.reidentify
    positive("controller.reidentify.after", reidentify.after, integer=True, zero=True)
    if reidentify.after and controller.refine != "particle_filter":
        raise ValueError(
            f"scenario controller.reidentify.after is {reidentify.after!r}: re-identification "
            "re-explores with the identifying filter and needs controller.refine "
            f"'particle_filter' (got {controller.refine!r}); set after: 0 to turn it off")
    if not (isinstance(reidentify.quantile, float) and 0.5 < reidentify.quantile <= 1.0):
        raise ValueError(f"scenario controller.reidentify.quantile is {reidentify.quantile!r}; "
                         "expected a probability in (0.5, 1] (1: no predictive check)")
    if not (isinstance(reidentify.broaden, (int, float)) and 0.0 < reidentify.broaden <= 1.0):
        raise ValueError(f"scenario controller.reidentify.broaden is {reidentify.broaden!r}; "
                         "expected a number in (0, 1]")
    positive("controller.reidentify.moves", reidentify.moves, integer=True)
    if reidentify.moves % 2:
        raise ValueError(f"scenario controller.reidentify.moves is {reidentify.moves!r}; "
                         "expected an even number (each move out is followed by the move back)")
    positive("controller.reidentify.amplitude", reidentify.amplitude)
    positive("controller.reidentify.max_count", reidentify.max_count, integer=True)
    positive("controller.reidentify.samples", reidentify.samples, integer=True)

    positive("pom.period", scenario.pom.period)
    if scenario.estimator.name == "particle_filter":  # the options its variant takes
        filter_options(scenario.filter, derived_chi_noise=derived_chi_noise(scenario))
    return scenario
