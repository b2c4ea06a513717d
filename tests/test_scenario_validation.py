"""ValidateScenario: a scenario is checked before anything is built or simulated."""

from __future__ import annotations

import glob

import pytest

from ijpf_drake.scenario import (
    HardwareStation,
    LoadScenario,
    Scenario,
    SimulationStation,
    ValidateScenario,
    scenario_names,
)

SIMULATION = "diagrams/simulation.yaml"
SCENARIO = "write_I_cylinder_truth"


@pytest.mark.parametrize("filename", sorted(glob.glob("diagrams/*.yaml")))
def test_every_shipped_scenario_is_valid(filename):
    for name in scenario_names(filename):
        scenario = LoadScenario(filename=filename, scenario_name=name)
        assert ValidateScenario(scenario) is scenario


@pytest.mark.parametrize("overrides, message", [
    ("{path: {name: 'text:HI?'}}", r"path \(name 'text:HI\?'\): no glyph for '\?' in 'HI\?'; "
                                   r"the font has '0123456789ABC"),
    ("{path: {name: spiral}}", r"unknown path 'spiral'; known paths are"),
    ("{path: {size: -0.01}}", r"path.size is -0.01; expected a positive finite number"),
    ("{path: {spacing: 0.0}}", r"path.spacing is 0.0; expected a positive finite number"),
    ("{path: {plane: xw}}", r"unknown plane 'xw'"),
    ("{station: !SimulationStation {object_name: teapot}}",
     r"station.object_name: unknown object 'teapot'; expected one of \['"),
    ("{station: !SimulationStation {object_name: missing/box.yaml}}",
     r"station.object_name: .*box.yaml"),
    ("{station: !SimulationStation {time_step: 0.0}}", r"station.time_step 0.0 must be positive"),
    ("{station: moon}", r"station must be !SimulationStation \{...\} or !HardwareStation"),
    ("{task_space: joint}", r"task_space is 'joint'; expected one of \['position', 'pose'\]"),
    ("{duration: 0.0}", r"duration is 0.0; expected a positive finite number"),
    ("{filter: {n_particles: 0}}", r"filter.n_particles is 0; expected an integer >= 1"),
    ("{filter: {sigma: -1.0}}", r"filter.sigma is -1.0; expected a positive"),
    ("{filter: {variant: best}}", r"filter.variant is 'best'; expected one of \[.*'classic'"),
    ("{filter: {weighting: both}}", r"filter.weighting is 'both'; expected one of"),
    ("{filter: {resampling: lottery}}", r"filter.resampling is 'lottery'; expected one of"),
    ("{filter: {backend: fortran}}", r"filter.backend is 'fortran'; expected one of"),
    ("{filter: {variant: tempered, jitter: paper}}",
     r"\['jitter'\] do not apply to filter.variant 'tempered'"),
    ("{estimator: {name: oracle}}", r"estimator.name is 'oracle'; expected one of "
                                    r"\['particle_filter', 'broyden'"),
    ("{exploration: {strategy: greedy}}", r"exploration.strategy is 'greedy'; expected one of "
                                          r"\['random', 'information', 'orthogonal'\]"),
    ("{filter: {variant: classic}, exploration: {strategy: information}}",
     r"exploration.strategy 'information' chooses "
                                               r"moves by the posterior's row covariance, "
                                               r"which filter.variant 'classic' does not"),
    ("{exploration: {pattern: zigzag}}", r"exploration.pattern is 'zigzag'; expected one of "
                                         r"\['walk', 'return', 'cycle'\]"),
    ("{exploration: {max_iterations: 0}}", r"exploration.max_iterations is 0; expected an "
                                           r"integer >= 1"),
    ("{exploration: {average_samples: 0}}", r"exploration.average_samples is 0"),
    ("{controller: {refine: magic}}", r"controller.refine is 'magic'; expected one of "
                                      r"\['none', 'broyden', 'rls', 'kalman', 'particle_filter'\]"),
    ("{filter: {variant: classic}, controller: {refine: particle_filter}}",
     r"controller.refine 'particle_filter' keeps "
                                                r"the identifying filter learning and needs "
                                                r".*got estimator.name 'particle_filter', "
                                                r"filter.variant 'classic'"),
    ("{controller: {at_limit: wrap}}", r"controller.at_limit is 'wrap'; expected one of "
                                       r"\['redistribute', 'clip'\]"),
    ("{controller: {tolerance: 0.0}}", r"controller.tolerance is 0.0; expected a positive"),
    ("{controller: {min_tension: -1.0e-3}}", r"controller.min_tension is -0.001; expected a "
                                             r"finite number >= 0"),
    ("{controller: {reidentify: {samples: 0}}}", r"controller.reidentify.samples is 0; "
                                                 r"expected an integer >= 1"),
    ("{controller: {reidentify: {after: -1}}}", r"controller.reidentify.after is -1; "
                                                r"expected an integer >= 0"),
    ("{controller: {refine: rls, reidentify: {after: 2}}}",
     r"controller.reidentify.after is 2: re-identification re-explores with the identifying "
     r"filter and needs controller.refine 'particle_filter' \(got 'rls'\)"),
    ("{pom: !GroundTruthPom {period: 0.0}}", r"pom.period is 0.0; expected a positive"),
])
def test_a_bad_field_is_named_in_one_line_when_the_scenario_is_loaded(overrides, message):
    with pytest.raises(ValueError, match=message) as raised:
        LoadScenario(filename=SIMULATION, scenario_name=SCENARIO, scenario_text=overrides)
    assert "\n" not in str(raised.value)


def test_the_station_is_one_of_the_union_and_only_the_simulated_one_has_an_object():
    scenario = Scenario(station=HardwareStation())
    assert ValidateScenario(scenario) is scenario
    with pytest.raises(ValueError, match=r"scenario station is 'hardware'; expected "
                                         r"!SimulationStation \{...\} or !HardwareStation"):
        ValidateScenario(Scenario(station="hardware"))
    with pytest.raises(ValueError, match="station.object_name: unknown object 'teapot'"):
        ValidateScenario(Scenario(station=SimulationStation(object_name="teapot")))
