"""The whole Diagram: hand station, POM estimator, self-identification, controller.

Recommended use::

    from ijpf_drake.scenario import LoadScenario
    from ijpf_drake.diagram import BuildHandDiagram

    scenario = LoadScenario(filename="diagrams/simulation.yaml",
                            scenario_name="write_I_cylinder_truth")
    handles = BuildHandDiagram(scenario)   # station: !HardwareStation for the real hand
    simulator = Simulator(handles.diagram)

The build order, one small ``Apply...Config`` step each::

    station            MakeHandStation(scenario, meshcat): the scenario's station union
    prior              the .npz of scenario.prior_file, checked against the hand
    pom                GroundTruthPom -> GroundTruthPomEstimator on sim.pom_true_pose
                       CameraPom      -> AprilTagPomEstimator on camera.rgb_image
    self-identification SelfIdentificationSystem(prior, scenario.filter, scenario.exploration,
                                                 scenario.estimator)
    controller         InverseJacobianController(path, scenario.controller)

Each system takes its typed config from the scenario (``FilterConfig``,
``ExplorationConfig``, ``EstimatorConfig``, ``ControllerConfig``, the ``pom``
union), so a parameter keeps its YAML name and type down to the system that
uses it; the Apply functions add only what the YAML does not hold (the
prior, the motor limits of the station, the POM noise a filter derives from
the POM source, the tag of the simulated object).
    wiring             pom -> ijpf, controller; ijpf -> controller -> station hand.position
    logging            VectorLogSinks of the signals :mod:`ijpf_drake.run` writes out

Everything that can be wrong with a scenario (an unknown object or path, a
missing prior, a prior of the wrong shape, a ground-truth POM on hardware)
fails here, at build time, with a message that names it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import PackageMap
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from ijpf_drake.core.paths import make_path
from ijpf_drake.core.pose import task_space_dimension
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.scenario import (
    CameraPom,
    GroundTruthPom,
    ResolvedControllerConfig,
    Scenario,
    derived_chi_noise,
)
from ijpf_drake.station import HandStation, MakeHandStation
from ijpf_drake.systems.controller import InverseJacobianController
from ijpf_drake.systems.particle_filter import SelfIdentificationSystem
from ijpf_drake.systems.pom_estimator import AprilTagPomEstimator, GroundTruthPomEstimator

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"

#: The signals logged for a run: (system name, output port name).
LOGGED_SIGNALS = (
    ("pom", "pom.pose"),
    ("pom", "pom.valid"),
    ("controller", "controller.motor_goals"),
    ("controller", "controller.target"),
    ("controller", "controller.phase"),
    ("ijpf", "ijpf.phase"),
    ("ijpf", "ijpf.iterations"),
    ("station", "hand.position_measured"),
)


@dataclasses.dataclass
class HandDiagram:
    """The built Diagram and handles to its parts."""

    scenario: Scenario
    diagram: Diagram
    station: HandStation
    prior: InverseJacobianPrior
    pom: GroundTruthPomEstimator | AprilTagPomEstimator
    self_identification: SelfIdentificationSystem
    controller: InverseJacobianController
    waypoints: np.ndarray
    loggers: dict[str, VectorLogSink]


def ResolvePath(uri: str) -> Path:
    """A ``package://ijpf_drake/...`` URI or a plain path, as an existing file path."""
    if uri.startswith("package://"):
        package_map = PackageMap()
        package_map.PopulateFromFolder(str(MODELS_DIR))
        package, _, relative = uri[len("package://"):].partition("/")
        if not package_map.Contains(package):
            raise ValueError(f"unknown package {package!r} in {uri!r}; known: "
                             f"{sorted(package_map.GetPackageNames())!r}")
        path = Path(package_map.GetPath(package)) / relative
    else:
        path = Path(uri).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"prior file {uri!r} not found (looked at {str(path)!r})")
    return path


def ApplyStationConfig(scenario: Scenario, builder: DiagramBuilder, *,
                       meshcat=None) -> HandStation:
    return builder.AddSystem(MakeHandStation(scenario, meshcat))


def ApplyPriorConfig(scenario: Scenario, station: HandStation) -> InverseJacobianPrior:
    n_task = task_space_dimension(scenario.task_space)
    n_motors = station.get_input_port(
        station.GetInputPort("hand.position").get_index()).size()
    path = ResolvePath(scenario.prior_file)
    prior = InverseJacobianPrior.load(path, n_motors=n_motors, n_task=n_task)
    if prior.task_space != scenario.task_space:
        raise ValueError(f"prior {str(path)!r} is for task space {prior.task_space!r} but the "
                         f"scenario asks for {scenario.task_space!r}")
    return prior


def ApplyPomConfig(scenario: Scenario, builder: DiagramBuilder, station: HandStation):
    config = scenario.pom
    if isinstance(config, GroundTruthPom):
        if station.hardware:
            raise ValueError("the ground-truth POM (pom: !GroundTruthPom) exists only in "
                             "simulation; use pom: !CameraPom on hardware")
        pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
            config=config, random_seed=scenario.random_seed))
        builder.Connect(station.GetOutputPort("sim.pom_true_pose"),
                        pom.GetInputPort("pom.true_pose"))
        return pom
    if isinstance(config, CameraPom):
        tag_id, tag_size = config.tag_id, config.tag_size
        if station.scene is not None:
            spec = station.scene.object_spec
            tag_id = spec.tag_id if tag_id < 0 else tag_id
            tag_size = spec.tag_size_m if tag_size <= 0 else tag_size
        if tag_id < 0 or tag_size <= 0:
            raise ValueError("pom: !CameraPom on hardware needs tag_id >= 0 and tag_size > 0 "
                             f"(the tag on the object), got {tag_id!r}, {tag_size!r}")
        pom = builder.AddNamedSystem("pom", AprilTagPomEstimator(
            config=dataclasses.replace(config, tag_id=tag_id, tag_size=tag_size),
            camera_info=station.camera_info))
        builder.Connect(station.GetOutputPort("camera.rgb_image"),
                        pom.GetInputPort("camera.rgb_image"))
        return pom
    raise ValueError(f"unknown POM source {config!r}")


def ApplySelfIdentificationConfig(scenario: Scenario, builder: DiagramBuilder,
                                  station: HandStation, prior: InverseJacobianPrior,
                                  initial_goals) -> SelfIdentificationSystem:
    return builder.AddNamedSystem("ijpf", SelfIdentificationSystem(
        prior=prior, filter_config=scenario.filter, exploration_config=scenario.exploration,
        estimator_config=scenario.estimator, motor_lower=station.motor_lower,
        motor_upper=station.motor_upper, initial_goals=initial_goals,
        random_seed=scenario.random_seed, derived_chi_noise=derived_chi_noise(scenario)))


def ApplyPathConfig(scenario: Scenario) -> np.ndarray:
    config = scenario.path
    return make_path(config.name, size=config.size, spacing=config.spacing, plane=config.plane,
                     offset=config.offset, anchor=config.anchor)


def ApplyControllerConfig(scenario: Scenario, builder: DiagramBuilder, station: HandStation,
                          waypoints: np.ndarray) -> InverseJacobianController:
    return builder.AddNamedSystem("controller", InverseJacobianController(
        waypoints=waypoints, task_space=scenario.task_space,
        n_motors=len(station.motor_lower), motor_lower=station.motor_lower,
        motor_upper=station.motor_upper, config=ResolvedControllerConfig(scenario),
        random_seed=scenario.random_seed,
        # A control step's POM move is one sample before it and one after.
        step_noise=derived_chi_noise(scenario, average_samples=1)))


def ConnectIdentificationAndControl(builder, *, pom, self_id, controller, measured_port,
                                    goal_port) -> None:
    """Wires the POM estimator, the self-identification and the controller to a hand
    whose measured motor angles are ``measured_port`` and motor goals ``goal_port``."""
    for system in (self_id, controller):
        builder.Connect(pom.GetOutputPort("pom.pose"), system.GetInputPort("pom.pose"))
        builder.Connect(pom.GetOutputPort("pom.valid"), system.GetInputPort("pom.valid"))
    for system in (self_id, controller):
        builder.Connect(measured_port, system.GetInputPort("hand.position_measured"))
    for name in ("ijpf.inverse_jacobian", "ijpf.converged", "ijpf.motor_goals"):
        builder.Connect(self_id.GetOutputPort(name), controller.GetInputPort(name))
    if controller.HasInputPort("ijpf.posterior"):  # refine: particle_filter
        builder.Connect(self_id.GetOutputPort("ijpf.posterior"),
                        controller.GetInputPort("ijpf.posterior"))
    builder.Connect(controller.GetOutputPort("controller.motor_goals"), goal_port)


def ApplyLoggingConfig(builder, systems: dict, period: float) -> dict[str, VectorLogSink]:
    loggers = {}
    for system_name, port_name in LOGGED_SIGNALS:
        port = systems[system_name].GetOutputPort(port_name)
        loggers[port_name] = LogVectorOutput(port, builder, period)
    return loggers


def BuildHandDiagram(scenario: Scenario, *, meshcat=None, initial_goals=None,
                     log_period: float = 0.01) -> HandDiagram:
    """Builds the Diagram of ``scenario`` (see the module docstring); its ``station``
    union picks the simulated or the real hand.

    Args:
        initial_goals: the motor goals that hold the settled grasp (sim: the
            :class:`~ijpf_drake.sim.grasp.GraspReport`'s); None latches the
            measured motor angles at the first tick (hardware).
    """
    builder = DiagramBuilder()
    station = ApplyStationConfig(scenario, builder, meshcat=meshcat)
    prior = ApplyPriorConfig(scenario, station)
    pom = ApplyPomConfig(scenario, builder, station)
    self_id = ApplySelfIdentificationConfig(scenario, builder, station, prior, initial_goals)
    waypoints = ApplyPathConfig(scenario)
    controller = ApplyControllerConfig(scenario, builder, station, waypoints)
    ConnectIdentificationAndControl(
        builder, pom=pom, self_id=self_id, controller=controller,
        measured_port=station.GetOutputPort("hand.position_measured"),
        goal_port=station.GetInputPort("hand.position"))
    loggers = ApplyLoggingConfig(
        builder, dict(station=station, pom=pom, ijpf=self_id, controller=controller),
        log_period)
    diagram = builder.Build()
    diagram.set_name("ijpf_hand")
    return HandDiagram(scenario=scenario, diagram=diagram, station=station, prior=prior,
                       pom=pom, self_identification=self_id, controller=controller,
                       waypoints=waypoints, loggers=loggers)
