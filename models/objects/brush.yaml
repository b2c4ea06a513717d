# The paper's brush (Fig. 3b and Sec. IV; sizes assumed). Its handle is square
# (30 x 30 mm), so that the swivelling fingers' pads meet its two edges, as on
# the round objects. On a 30 x 24 mm handle they met its flat face and the
# thumb shifted the brush 1.2 mm per 0.02 rad step, twenty times its moves
# along x and z (condition number 25.8, drift 0.021 mm/s with the stiction
# contact model: `ijpf sim grasp --object brush` with the handle
# [0.030, 0.024, 0.070] and grasp offset y 0.007). Its tag is 14 mm: the
# settled brush sits 10-11 mm off the camera's axis at 50 mm, where a 16 mm
# tag's edge came within 7 px of the image's (at the 4 ms plant step).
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
brush:
  shape: !Brush {handle: [0.03, 0.03, 0.07], head: [0.045, 0.036, 0.016]}
  mass: 0.055
  friction: 0.5
  color: [0.45, 0.28, 0.12, 1.0]
  tag: {id: 7, size: 0.014, position: [0.0, 0.0, -0.035]}
  grasp: {offset: [0.0, 0.009, 0.089]}
