"""Grasp-change disturbances of a simulated run: the Jacobian changes mid-path.

Recommended import::

    from ijpf_drake.sim.disturbances import Push, SpringChange

A scenario lists them under ``disturbances`` (simulation only)::

    disturbances:
      - !SpringChange {after_waypoints: 4, finger: right, factor: 1.5}
      - !Push {after_waypoints: 4, force: [0.0, 1.5, 0.0], duration: 0.1}

Each fires once, as soon as the controller has reached ``after_waypoints``
waypoints of its path (0: when control starts), so it falls in the middle of
the path however long self-identification took:

:class:`SpringChange`
    both joint springs (``RevoluteSpring``, proximal and distal) of one
    finger get ``factor`` times their stiffness: the finger now pushes on
    the object with another force for the same tendon length, the grasp
    settles elsewhere and its Jacobian changes (a tendon that stretched or a
    spring that tired, on a real hand).
:class:`Push`
    an external force ``force`` (N, in the palm camera's frame, the frame of
    the paths) on the object's centre of mass for ``duration`` seconds (the
    scene's :class:`~ijpf_drake.sim.scene.ObjectPush`): the object shifts in
    the grasp.

:class:`DisturbanceSchedule` applies them; the simulation driver
(``ijpf_drake.run``) calls :meth:`DisturbanceSchedule.Apply` between its
``AdvanceTo`` steps (0.1 s apart), and the run's ``summary.json`` lists what
fired and when (``disturbances``). Changing a parameter of the plant is the
driver's job in Drake (a system cannot change another's parameters), so a
script that runs its own ``Simulator`` calls ``Apply`` the same way.
"""

import dataclasses

import numpy as np
from pydrake.multibody.tree import ForceElementIndex, RevoluteSpring

from ijpf_drake.sim.model_o_parameters import FINGER_NAMES


@dataclasses.dataclass
class SpringChange:
    """One finger's joint springs scaled by ``factor`` after ``after_waypoints`` waypoints."""

    after_waypoints: int = 1
    finger: str = "right"
    factor: float = 1.5


@dataclasses.dataclass
class Push:
    """A push on the object (``force`` N, camera frame, for ``duration`` s) after
    ``after_waypoints`` waypoints."""

    after_waypoints: int = 1
    force: list[float] = dataclasses.field(default_factory=lambda: [0.0, 1.0, 0.0])
    duration: float = 0.1


DISTURBANCES = (SpringChange, Push)
"""The disturbance kinds a scenario's ``disturbances`` list takes."""


def CheckDisturbance(disturbance, *, where: str = "disturbances") -> None:
    """Raises ValueError (one line, naming ``where``) for a malformed disturbance."""
    if not isinstance(disturbance, DISTURBANCES):
        raise ValueError(f"{where} must be !SpringChange {{...}} or !Push {{...}}, got "
                         f"{disturbance!r}")
    after = disturbance.after_waypoints
    if isinstance(after, bool) or not isinstance(after, int) or after < 0:
        raise ValueError(f"{where}.after_waypoints must be an integer >= 0, got {after!r}")
    if isinstance(disturbance, SpringChange):
        if disturbance.finger not in FINGER_NAMES:
            raise ValueError(f"{where}.finger must be one of {list(FINGER_NAMES)!r}, got "
                             f"{disturbance.finger!r}")
        if not (np.isfinite(disturbance.factor) and disturbance.factor > 0.0):
            raise ValueError(f"{where}.factor must be a positive number, got "
                             f"{disturbance.factor!r}")
        return
    force = np.asarray(disturbance.force, dtype=float)
    if force.shape != (3,) or not np.all(np.isfinite(force)):
        raise ValueError(f"{where}.force must be 3 finite newtons [fx, fy, fz] (camera "
                         f"frame), got {disturbance.force!r}")
    if not (np.isfinite(disturbance.duration) and disturbance.duration > 0.0):
        raise ValueError(f"{where}.duration must be a positive number of seconds, got "
                         f"{disturbance.duration!r}")


def _finger_springs(plant, hand_instance, finger: str) -> list[RevoluteSpring]:
    joints = {f"{finger}_proximal_joint", f"{finger}_distal_joint"}
    springs = []
    for index in range(plant.num_force_elements()):
        element = plant.get_force_element(ForceElementIndex(index))
        if (isinstance(element, RevoluteSpring) and element.model_instance() == hand_instance
                and element.joint().name() in joints):
            springs.append(element)
    if len(springs) != 2:
        raise RuntimeError(f"the {finger} finger has {len(springs)} joint springs in the plant, "
                           "not its proximal and distal ones")
    return springs


class DisturbanceSchedule:
    """Fires a scenario's disturbances on a simulated station, once each.

    Args:
        disturbances: :class:`SpringChange` and :class:`Push` entries.
        station: the :class:`~ijpf_drake.station.HandStation` (simulated).
    """

    def __init__(self, disturbances, station):
        disturbances = list(disturbances or [])
        for index, disturbance in enumerate(disturbances):
            CheckDisturbance(disturbance, where=f"disturbances[{index}]")
        if disturbances and station.scene is None:
            raise ValueError("disturbances act on the simulated hand; the hardware station "
                             "takes none")
        self._disturbances = disturbances
        self._station = station
        self._pending = list(range(len(disturbances)))
        self.applied: list[dict] = []
        """What fired: ``kind``, ``time`` (s), ``waypoints_reached`` and the disturbance's
        fields, in firing order."""

    def Apply(self, root_context, *, waypoints_reached: int, controlling: bool) -> None:
        """Fires every pending disturbance that is due (``controlling``: control has
        started; ``waypoints_reached``: waypoints the controller has reached)."""
        if not controlling:
            return
        for index in list(self._pending):
            disturbance = self._disturbances[index]
            if waypoints_reached < disturbance.after_waypoints:
                continue
            self._pending.remove(index)
            self._fire(disturbance, root_context)
            self.applied.append({"kind": type(disturbance).__name__,
                                 "time": float(root_context.get_time()),
                                 "waypoints_reached": int(waypoints_reached),
                                 **dataclasses.asdict(disturbance)})

    def _fire(self, disturbance, root_context) -> None:
        scene = self._station.scene
        plant_context = scene.plant.GetMyMutableContextFromRoot(root_context)
        if isinstance(disturbance, SpringChange):
            for spring in _finger_springs(scene.plant, scene.hand_instance, disturbance.finger):
                spring.SetStiffness(plant_context,
                                    disturbance.factor * spring.GetStiffness(plant_context))
            return
        R_WC = scene.camera_frame.CalcPoseInWorld(plant_context).rotation()
        scene.push.SetPush(scene.push.GetMyMutableContextFromRoot(root_context),
                           start=root_context.get_time(), duration=disturbance.duration,
                           force_W=R_WC.multiply(np.asarray(disturbance.force, dtype=float)))
