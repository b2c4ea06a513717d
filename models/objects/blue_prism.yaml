# The paper's blue prism (Fig. 3b and Sec. IV): a triangular prism, 46 mm side,
# 40 mm high (size assumed).
#
# Assumed, as for every catalogue object: the mass (a printed or wooden object
# of that size); the tag id (0 to 7 in the paper's order); the tag size (fits
# the tag face and stays in the camera's view, checked by tests/sim); the grasp
# offset: z puts the object's far end, away from the palm, at about 124 mm,
# just beyond the straight fingertips, so that the pads meet its side faces and
# not its far edge; y puts its face towards the fingers at about y = 24 mm, so
# that the two fingers, which converge at 45 degrees abduction, touch it before
# their tips touch each other; friction 0.6 for printed plastic, 0.5 for wood.
# The format: ijpf_drake/sim/objects.py and models/objects/README.md.
blue_prism:
  shape: !TrianglePrism {side: 0.046, height: 0.04}
  mass: 0.03
  friction: 0.6
  color: [0.2, 0.4, 0.9, 1.0]
  tag: {id: 6, size: 0.014, position: [0.0, 0.0, -0.02]}
  grasp: {offset: [0.0, 0.004, 0.104]}
