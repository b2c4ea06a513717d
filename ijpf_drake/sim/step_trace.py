"""The time course of one motor step of the simulated grasp (``ijpf sim step``).

``ijpf sim grasp`` summarises each 0.02 rad motor step by its displacement,
settling time and return error. This command shows how the grasp gets
there, to tell a lagging response from a creeping one: it grasps the object,
holds the settled goals for ``--settle`` seconds, steps one motor's goal by
``--step`` for ``--duration`` seconds, then returns it for as long, and at
roughly log-spaced times (10 ms, 20 ms, 50 ms, 0.1 s, 0.2 s, ... and the end
of each phase) records, relative to the start of the step:

- ``pom_mm``: the POM displacement (camera frame, mm);
- ``motor_mrad``: the three spool angles' change (mrad);
- ``tendon_tension_n``: the three tendon tensions' change (N);
- ``joints_mrad``: the change of every other hand joint (finger flexion,
  lateral bending, swivel; mrad);
- ``object_rotation_mrad``: the object's rotation since the step began, as
  a rotation vector (axis times angle) in the camera frame (mrad);
- ``contacts``: each contact between two bodies: its normal force (N), the
  ratio of its tangential to its normal force (sliding needs the friction
  coefficient, 1 on the pads), its slip, the bodies' relative tangential
  speed (mm/s) averaged over the contact surface's faces (the point's slip
  speed for a point contact), and the bodies' relative angular velocity
  split into its spin about the contact normal and its rolling part across
  it (mrad/s). A rotation of the object that pivots on a pad shows as spin
  or roll at almost no slip.

The summary gives the POM displacement at 0.4 s (the window of
``ijpf sim grasp``) and at the end of the step, and the return error at the
end of the return. A grasp that settles shows the same displacement at both;
one that creeps keeps growing (docs/results/grasps.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ijpf_drake.sim.grasp import BuildGraspedScene, FindMotorGoalPort, FixMotorGoal
from ijpf_drake.sim.grasp_report import CalcPomPositionMm
from ijpf_drake.sim.scene import (
    FINGER_NAMES,
    CalcTendonTensions,
    HandSimulationConfig,
)
from ijpf_drake.sim.stiction import CalcMeanContactNormal, CalcSlipAtContact, SplitAlongNormal

#: The sample times of each phase (s), kept up to its duration.
_MARKS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.8, 1.6, 3.2, 6.4, 12.8)

#: The window of ``ijpf sim grasp``'s step (s).
_GRASP_WINDOW = 0.4


@dataclasses.dataclass
class StepTrace:
    """One motor step and return, sampled (see the module docstring).

    Args:
        object: the object's name.
        motor: the stepped motor (right, left or thumb).
        step_rad: the goal step (rad).
        phase: per sample, "step" or "return".
        times_s: per sample, the time since the start of its phase (s).
        pom_mm: per sample, the POM displacement since the step began (mm).
        motor_mrad: per sample, the spool angles' change (mrad), [right, left, thumb].
        tendon_tension_n: per sample, the tendon tensions' change (N).
        joints_mrad: joint name to its per-sample change (mrad).
        object_rotation_mrad: per sample, the object's rotation vector since
            the step began, in the camera frame (mrad).
        contacts: per sample, the contacts (dicts with ``bodies``,
            ``normal_force_n``, ``tangential_ratio``, ``slip_mm_per_s``,
            ``spin_mrad_per_s``, ``roll_mrad_per_s``).
        step_at_window_mm: ``|pom|`` at 0.4 s into the step (None when the
            step is shorter).
        step_at_end_mm: ``|pom|`` at the end of the step.
        return_error_mm: ``|pom|`` at the end of the return.
    """

    object: str
    motor: str
    step_rad: float
    phase: list
    times_s: list
    pom_mm: list
    motor_mrad: list
    tendon_tension_n: list
    joints_mrad: dict
    object_rotation_mrad: list
    contacts: list
    step_at_window_mm: float | None
    step_at_end_mm: float
    return_error_mm: float


def _spin_and_roll(body_m, body_n, plant_context, normal) -> tuple[float, float]:
    """|spin| and |roll| (mrad/s) of ``body_n`` relative to ``body_m`` about
    the unit contact ``normal``."""
    w = (body_n.EvalSpatialVelocityInWorld(plant_context).rotational()
         - body_m.EvalSpatialVelocityInWorld(plant_context).rotational())
    spin, roll = SplitAlongNormal(w, normal)
    return 1e3 * spin, 1e3 * roll


def CalcObjectRotationMrad(scene, plant_context, R_CO_start) -> np.ndarray:
    """The object's rotation since its camera-frame orientation was
    ``R_CO_start`` (a ``RotationMatrix``), as a rotation vector in the
    camera frame (mrad)."""
    R_CO = scene.plant.CalcRelativeRotationMatrix(plant_context, scene.camera_frame,
                                                  scene.object_body.body_frame())
    change = R_CO.multiply(R_CO_start.inverse()).ToAngleAxis()
    return 1e3 * change.angle() * change.axis()


def CalcContactSlip(plant, scene_graph, plant_context) -> list[dict]:
    """Each contact's bodies, normal force (N), tangential-to-normal force
    ratio and mean slip speed (mm/s); see the module docstring."""
    inspector = scene_graph.model_inspector()
    results = plant.get_contact_results_output_port().Eval(plant_context)
    contacts = []
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        body_m = plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_M()))
        body_n = plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_N()))
        motion_n = (body_n.EvalPoseInWorld(plant_context),
                    body_n.EvalSpatialVelocityInWorld(plant_context))
        motion_m = (body_m.EvalPoseInWorld(plant_context),
                    body_m.EvalSpatialVelocityInWorld(plant_context))
        slips = [np.linalg.norm(CalcSlipAtContact(*motion_n, *motion_m, surface.centroid(face),
                                                  surface.face_normal(face))[0])
                 for face in range(surface.num_faces())]
        normal = CalcMeanContactNormal(surface)
        normal_force, tangential_force = SplitAlongNormal(info.F_Ac_W().translational(), normal)
        spin, roll = _spin_and_roll(body_m, body_n, plant_context, normal)
        contacts.append(dict(bodies=[body_m.name(), body_n.name()],
                             normal_force_n=normal_force,
                             tangential_ratio=tangential_force / normal_force,
                             slip_mm_per_s=1e3 * float(np.mean(slips)),
                             spin_mrad_per_s=spin, roll_mrad_per_s=roll))
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        normal_force, tangential_force = SplitAlongNormal(info.contact_force(),
                                                          info.point_pair().nhat_BA_W)
        body_a, body_b = plant.get_body(info.bodyA_index()), plant.get_body(info.bodyB_index())
        spin, roll = _spin_and_roll(body_a, body_b, plant_context, info.point_pair().nhat_BA_W)
        contacts.append(dict(bodies=[body_a.name(), body_b.name()],
                             normal_force_n=normal_force,
                             tangential_ratio=tangential_force / max(normal_force, 1e-12),
                             slip_mm_per_s=1e3 * float(info.slip_speed()),
                             spin_mrad_per_s=spin, roll_mrad_per_s=roll))
    return contacts


def _marks(duration: float) -> list[float]:
    return [m for m in _MARKS if m < duration - 1e-9] + [duration]


def CheckStepOptions(*, motor: str, step: float, duration: float, settle: float) -> None:
    """Raises ValueError naming the first bad option: ``motor`` one of
    right, left, thumb; ``step`` a nonzero finite angle below 0.2 rad;
    ``duration`` at least 10 ms; ``settle`` not negative."""
    if motor not in FINGER_NAMES:
        raise ValueError(f"motor {motor!r} is not one of {list(FINGER_NAMES)}")
    if not (np.isfinite(step) and 0.0 < abs(step) <= 0.2):
        raise ValueError(f"step must be a nonzero angle of at most 0.2 rad, got {step!r}")
    if not duration >= 0.01:
        raise ValueError(f"duration must be at least 0.01 s, got {duration!r}")
    if not settle >= 0.0:
        raise ValueError(f"settle must not be negative, got {settle!r}")


def TraceMotorStep(object_name: str, *, motor: str = "thumb", step: float = 0.02,
                   duration: float = 1.6, settle: float = 1.0,
                   config: HandSimulationConfig | None = None) -> StepTrace:
    """Grasps ``object_name``, steps ``motor``'s goal by ``step`` rad for
    ``duration`` s after ``settle`` s at the settled goals, returns it for
    ``duration`` s, and samples the grasp (see the module docstring)."""
    CheckStepOptions(motor=motor, step=step, duration=duration, settle=settle)
    if config is None:
        config = HandSimulationConfig()
    config = dataclasses.replace(config, object_name=object_name, camera_enabled=False)
    grasped = BuildGraspedScene(config)
    scene, simulator = grasped.scene, grasped.simulator
    plant = scene.plant
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyContextFromRoot(context)
    port = FindMotorGoalPort(simulator, scene)
    goals = grasped.report.motor_goals
    motor_indices = {joint.index() for joint in scene.motor_joints}
    joints = [plant.get_joint(index) for index in plant.GetJointIndices(scene.hand_instance)]
    joints = [joint for joint in joints
              if joint.num_positions() == 1 and joint.index() not in motor_indices]

    simulator.AdvanceTo(context.get_time() + settle)

    def pom():
        return CalcPomPositionMm(scene, context)

    def angles(chosen):
        return np.array([joint.GetOnePosition(plant_context) for joint in chosen])

    pom0, motors0, joints0 = pom(), angles(scene.motor_joints), angles(joints)
    tensions0 = CalcTendonTensions(scene, plant_context)
    R_CO0 = plant.CalcRelativeRotationMatrix(plant_context, scene.camera_frame,
                                             scene.object_body.body_frame())
    phase, times, poms, motors, tensions, changes, contacts = [], [], [], [], [], [], []
    rotations = []
    delta = np.zeros(len(FINGER_NAMES))
    delta[FINGER_NAMES.index(motor)] = step
    window = None
    for name, target in (("step", goals + delta), ("return", goals)):
        FixMotorGoal(port, context, scene, target)
        start = context.get_time()
        for mark in _marks(duration):
            simulator.AdvanceTo(start + mark)
            phase.append(name)
            times.append(mark)
            poms.append((pom() - pom0).tolist())
            motors.append((1e3 * (angles(scene.motor_joints) - motors0)).tolist())
            tensions.append((CalcTendonTensions(scene, plant_context) - tensions0).tolist())
            changes.append(1e3 * (angles(joints) - joints0))
            rotations.append(CalcObjectRotationMrad(scene, plant_context, R_CO0).tolist())
            contacts.append(CalcContactSlip(plant, scene.scene_graph, plant_context))
            if name == "step" and abs(mark - _GRASP_WINDOW) < 1e-9:
                window = float(np.linalg.norm(poms[-1]))
        if name == "step":
            at_end = float(np.linalg.norm(poms[-1]))
    changes = np.array(changes)
    return StepTrace(
        object=object_name, motor=motor, step_rad=step, phase=phase, times_s=times,
        pom_mm=poms, motor_mrad=motors, tendon_tension_n=tensions,
        joints_mrad={joint.name(): changes[:, k].tolist() for k, joint in enumerate(joints)},
        object_rotation_mrad=rotations, contacts=contacts,
        step_at_window_mm=window, step_at_end_mm=at_end,
        return_error_mm=float(np.linalg.norm(poms[-1])))


def FormatTrace(trace: StepTrace, *, num_joints: int = 4) -> str:
    """A Markdown table of the trace: the POM, the object's rotation, the
    stepped motor and its tendon, the ``num_joints`` joints that moved most,
    and the largest slip, spin and tangential-to-normal force ratio of the
    object's contacts."""
    motor = FINGER_NAMES.index(trace.motor)
    moved = sorted(trace.joints_mrad,
                   key=lambda name: -max(abs(v) for v in trace.joints_mrad[name]))[:num_joints]
    names = [name.removesuffix("_joint") for name in moved]
    header = (["phase", "t s", "POM mm", "POM x, y, z mm", "object rotation mrad",
               f"{trace.motor} motor mrad", f"{trace.motor} tendon N"]
              + [f"{name} mrad" for name in names]
              + ["object slip mm/s (max)", "spin mrad/s (max)", "ft/fn (max)"])
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for k, t in enumerate(trace.times_s):
        p = np.array(trace.pom_mm[k])
        cells = [trace.phase[k], f"{t:g}", f"{np.linalg.norm(p):.4f}",
                 ", ".join(f"{v:+.4f}" for v in p),
                 f"{np.linalg.norm(trace.object_rotation_mrad[k]):.3f}",
                 f"{trace.motor_mrad[k][motor]:+.3f}", f"{trace.tendon_tension_n[k][motor]:+.3f}"]
        cells += [f"{trace.joints_mrad[name][k]:+.3f}" for name in moved]
        held = [c for c in trace.contacts[k] if trace.object in c["bodies"]]
        cells += ([f"{max(c['slip_mm_per_s'] for c in held):.4f}",
                   f"{max(c['spin_mrad_per_s'] for c in held):.3f}",
                   f"{max(c['tangential_ratio'] for c in held):.3f}"] if held else ["-"] * 3)
        lines.append("| " + " | ".join(cells) + " |")
    window = ("-" if trace.step_at_window_mm is None else f"{trace.step_at_window_mm:.4f}")
    last_step = trace.phase.index("return") - 1
    lines.append("")
    lines.append(f"{trace.object}, {trace.motor} {trace.step_rad:+g} rad: POM {window} mm at "
                 f"{_GRASP_WINDOW:g} s, {trace.step_at_end_mm:.4f} mm at the end of the step; "
                 f"return error {trace.return_error_mm:.4f} mm; the object turned "
                 f"{np.linalg.norm(trace.object_rotation_mrad[last_step]):.3f} mrad in the step")
    return "\n".join(lines)
