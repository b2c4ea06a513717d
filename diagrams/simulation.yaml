# Named simulation scenarios of the Model O writing with a grasped object.
# Letters and shapes are 10 mm (the paper does not give its letter sizes; its
# Fig. 5 paths are 5.4 and 12.1 mm), centred on where the POM settles, but
# for the cuboid's A, placed where its grasp reaches, and the pear's star,
# sized to its grasp's reach.
# Run one with:  ijpf run diagrams/simulation.yaml --scenario NAME --out out/NAME
# (the first scenario is the default). The schema is ijpf_drake/scenario.py:
# keys left out keep their defaults there. Units: m, rad, s.

# The main job: the yellow cylinder writes the letter I (the paper's Fig. 4
# writes its I with the cylinder), POM from the true tag pose plus 0.05 mm
# of noise.
write_I_cylinder_truth:
  random_seed: 1
  station: !SimulationStation {object_name: yellow_cylinder}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_I, size: 0.01}

# The letter I through the rendered palm camera and AprilTag detection
# (slower), written by the blue oval: the cylinder's tag, 43 mm from the
# camera, leaves the view a few mm into the letter (its run reached 7 of 12).
# Seed 0 writes all 12 waypoints (docs/results/scenarios.md).
write_I_oval_camera:
  random_seed: 0
  station: !SimulationStation {object_name: blue_oval}
  pom: !CameraPom {period: 0.0333333}
  path: {name: letter_I, size: 0.01}

# The white cuboid writes the letter I; on the shipped hand it reaches only
# 8 of the I's 12 waypoints (docs/results/scenarios.md; known_limits.md, its reach).
write_I_cuboid_truth:
  random_seed: 1
  station: !SimulationStation {object_name: white_cuboid}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_I, size: 0.01}

# The blue oval traces a 10 mm square.
square_oval_truth:
  random_seed: 2
  station: !SimulationStation {object_name: blue_oval}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: square, size: 0.01}

# The other two pairings of the white cuboid and the blue oval with the
# letter I and the square.
write_I_oval_truth:
  random_seed: 3
  station: !SimulationStation {object_name: blue_oval}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_I, size: 0.01}

square_cuboid_truth:
  random_seed: 4
  station: !SimulationStation {object_name: white_cuboid}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: square, size: 0.01}

# "ICRA" as in the paper's Fig. 4: one letter per object.
write_ICRA_I_cylinder_truth:
  random_seed: 11
  station: !SimulationStation {object_name: yellow_cylinder}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_I, size: 0.01}

write_ICRA_C_oval_truth:
  random_seed: 12
  station: !SimulationStation {object_name: blue_oval}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_C, size: 0.01}

write_ICRA_R_hexagon_truth:
  random_seed: 13
  station: !SimulationStation {object_name: red_hexagon}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_R, size: 0.01}

# The cuboid's A is the paper's 10 mm, placed 3 mm along -y (down in the
# camera image), where its grasp reaches further: centred on where control
# starts its feet leave the ray polygon of models/reach.json by 0.80 mm (the
# +x+y and -x+y rays end at the lower motor limit), and from the grasp's own
# inverse Jacobian (ijpf experiment writing --oracle) it reaches 11 of its 19
# waypoints, against 19 of 19 placed here (1.13 mm inside the polygon: ijpf
# experiment writing --objects white_cuboid --paths letter_A --fit_reach
# prints this place). The pear's star is sized to its grasp's reach, 7 mm
# instead of 10: placed anywhere at 10 mm it stays within 0.12 mm of the
# polygon's edge and reaches 13 of 21 waypoints from its own inverse Jacobian,
# and it completes at 7 (docs/results/known_limits.md).
write_ICRA_A_cuboid_truth:
  random_seed: 14
  station: !SimulationStation {object_name: white_cuboid}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_A, size: 0.01, offset: [0.0, -0.003, 0.0]}

# The shapes of the paper's Fig. 5.
heart_small_prism_truth:
  random_seed: 21
  station: !SimulationStation {object_name: blue_prism}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: heart_small, spacing: 0.001}

heart_big_prism_truth:
  random_seed: 22
  station: !SimulationStation {object_name: blue_prism}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: heart_big}

star_pear_truth:
  random_seed: 23
  station: !SimulationStation {object_name: yellow_pear}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: star, size: 0.007}

brush_pattern_truth:
  random_seed: 24
  station: !SimulationStation {object_name: brush}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: brush, size: 0.01}

# The grasp changes in the middle of the letter I (sim/disturbances.py): the
# identifying filter keeps learning during control (the defaults: the
# tempered filter, returning moves, 30 POM samples a pose, refine:
# particle_filter) and the controller re-identifies as soon as one control
# step's POM move is left out by the innovation gate or the error to the
# waypoint grows (reidentify.after: 1; the default waits for 2).
# grasp_change_tendon: after 4 waypoints the thumb's springs lose half their
# stiffness (the held POM moves 1.2 mm). grasp_change_push: after 4 waypoints a 12 N push
# across the fingers for 0.2 s slides the object in the grasp. Of the study's seeds 0, 1
# and 2 (README's results) the push runs seed 0, re-identified 0.22 s after the push, and
# the springs seed 1, re-identified 0.25 s after the change; all six runs complete, and
# so they do without re-identification (the refinement during control absorbs these
# changes; tests/systems/test_controller_reidentify.py shows a run that fails without).
grasp_change_tendon:
  random_seed: 1
  station: !SimulationStation {object_name: yellow_cylinder}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_I, size: 0.01}
  controller: {reidentify: {after: 1}}
  disturbances:
    - !SpringChange {after_waypoints: 4, finger: thumb, factor: 0.5}

grasp_change_push:
  random_seed: 0
  station: !SimulationStation {object_name: yellow_cylinder}
  pom: !GroundTruthPom {position_noise: 5.0e-5}
  path: {name: letter_I, size: 0.01}
  controller: {reidentify: {after: 1}}
  disturbances:
    - !Push {after_waypoints: 4, force: [12.0, 0.0, 0.0], duration: 0.2}
