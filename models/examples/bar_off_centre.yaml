# A 30 x 30 x 90 mm bar held off-centre (issue 26): its long axis across the
# fingers (the hand's x) and the grasp 20 mm from its middle, so the bar
# overhangs the right finger by 65 mm and the left by 25 mm.
#
# Assumed, as for the catalogue objects (models/objects/*.yaml): the mass (a
# printed bar of that size); the tag (id 20, not a catalogue id; 16 mm, under
# the palm centre: 20 mm from the bar's middle towards -x); the grasp offset:
# z puts the far face at about 124 mm, just beyond the straight fingertips, and
# y its face towards the fingers at about 24 mm. The format:
# ijpf_drake/sim/objects.py and models/objects/README.md.
bar_off_centre:
  shape: !Box {size: [0.09, 0.03, 0.03]}
  mass: 0.05
  friction: 0.6
  color: [0.55, 0.35, 0.75, 1.0]
  tag: {id: 20, size: 0.016, position: [-0.02, 0.0, -0.015]}
  grasp: {offset: [0.02, 0.009, 0.109]}
