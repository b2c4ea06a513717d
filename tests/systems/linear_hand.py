"""A linear stand-in for the hand, for testing the Drake systems quickly.

Motor positions approach their goals with a first-order lag; the POM moves by
``jacobian @ (motor - motor0)`` (position) and its orientation by a rotation
vector ``rotation_jacobian @ (motor - motor0)``. It exports the same
``hand.position`` / ``hand.position_measured`` ports as the hand stations and
the ground truth as ``pom.true_pose``.

Optionally the grasp changes at ``change_time``: from then on the POM moves by
``jacobian_after`` times the motors' motion since that moment (a push that
shifted the object, a spring that changed), continuously.

Optionally each motor pulls a tendon that goes slack below ``slack_angle``:
above it the tendon's pull makes the servo lag its goal by
``lag_fraction * (goal - slack_angle)`` (a stiff spring against a position
servo), below it the motor moves freely and the POM no longer follows it.

:func:`filter_config`, :func:`exploration_config` and :func:`controller_config`
are the systems' typed configs these tests run the stand-in hand with.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ijpf_drake.core.pose import quaternion_multiply, rotation_vector_to_quaternion
from ijpf_drake.scenario import ControllerConfig, ExplorationConfig, FilterConfig


class LinearHand(LeafSystem):
    def __init__(self, *, jacobian, initial_motors, rotation_jacobian=None, time_constant=0.03,
                 time_step=0.002, initial_position=(0.0, 0.0, 0.06), slack_angle=None,
                 lag_fraction=0.0, jacobian_after=None, change_time=np.inf):
        super().__init__()
        self._jacobian = np.asarray(jacobian, dtype=float)
        self._jacobian_after = (self._jacobian if jacobian_after is None
                                else np.asarray(jacobian_after, dtype=float))
        self._change_time = float(change_time)
        m = self._jacobian.shape[1]
        self._slack = np.full(m, -np.inf) if slack_angle is None else np.asarray(
            slack_angle, dtype=float)
        self._lag_fraction = float(lag_fraction)
        self._rotation_jacobian = (np.zeros((3, m)) if rotation_jacobian is None
                                   else np.asarray(rotation_jacobian, dtype=float))
        self._motor0 = np.asarray(initial_motors, dtype=float)
        self._position0 = np.asarray(initial_position, dtype=float)
        self._alpha = time_step / time_constant
        self._motor_state = self.DeclareDiscreteState(self._motor0)
        # The motors when the grasp changed (NaN before).
        self._changed_at = self.DeclareDiscreteState(np.full(m, np.nan))
        self.DeclareVectorInputPort("hand.position", m)
        self.DeclareStateOutputPort("hand.position_measured", self._motor_state)
        self.DeclareVectorOutputPort("pom.true_pose", 7, self._calc_pose,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)

    def _update(self, context, discrete_state):
        motors = context.get_discrete_state(self._motor_state).get_value()
        if context.get_time() >= self._change_time and np.isnan(
                context.get_discrete_state(self._changed_at).get_value()[0]):
            discrete_state.get_mutable_vector(self._changed_at).SetFromVector(motors)
        goals = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        lag = self._lag_fraction * np.where(
            np.isfinite(self._slack), np.maximum(0.0, goals - self._slack), 0.0)
        discrete_state.get_mutable_vector(self._motor_state).SetFromVector(
            motors + self._alpha * (goals - lag - motors))

    def _calc_pose(self, context, output: BasicVector):
        motors = context.get_discrete_state(self._motor_state).get_value()
        motion = np.maximum(motors, self._slack) - np.maximum(self._motor0, self._slack)
        position = self._position0 + self._jacobian @ motion
        changed_at = context.get_discrete_state(self._changed_at).get_value()
        if not np.isnan(changed_at[0]):
            since = motion - (np.maximum(changed_at, self._slack)
                              - np.maximum(self._motor0, self._slack))
            position += (self._jacobian_after - self._jacobian) @ since
        q = quaternion_multiply(np.array([1.0, 0, 0, 0]),
                                rotation_vector_to_quaternion(self._rotation_jacobian @ motion))
        output.SetFromVector(np.concatenate([position, q]))


def filter_config(**fields) -> FilterConfig:
    """The filter these tests identify the stand-in hand with: the classic filter
    with the core filter's own defaults (sigma 3 mrad, per-motor weighting),
    ``fields`` on top."""
    return FilterConfig(**{"variant": "classic", "sigma": 3e-3, "weighting": "per_motor",
                           **fields})


def exploration_config(**fields) -> ExplorationConfig:
    """The paper's exploration: a random walk of moves of up to 0.02 rad, one POM
    sample per pose, ``fields`` on top."""
    return ExplorationConfig(**{"amplitude": 0.02, "average_samples": 1, "pattern": "walk",
                                **fields})


def controller_config(**fields) -> ControllerConfig:
    """Algorithm 2 as printed (no refinement, no fault distance, no innovation gate),
    1 mm tolerance and 0.03 rad steps, ``fields`` on top."""
    return ControllerConfig(**{"tolerance": 1e-3, "max_step": 0.03, "max_error": np.inf,
                               "refine": "none", "refine_max_innovation": np.inf, **fields})


def tempered_posterior(mean, *, std_fraction: float, floor_fraction: float,
                       n_particles: int, seed: int):
    """A tempered filter whose posterior (its prior: no move yet) is about ``mean`` (an
    inverse Jacobian), with std ``std_fraction |mean| + floor_fraction max|mean|``."""
    from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata
    from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter

    mean = np.asarray(mean, dtype=float)
    prior = InverseJacobianPrior(
        mean=mean, std=std_fraction * np.abs(mean) + floor_fraction * np.abs(mean).max(),
        metadata=PriorMetadata(hand="linear", task_space="position", units="rad/m",
                               n_samples=1, perturbation_rad=0.0, method="test"))
    return TemperedInverseJacobianFilter(prior, n_particles=n_particles, chi_noise=2.8e-5,
                                         rng=np.random.default_rng(seed))
