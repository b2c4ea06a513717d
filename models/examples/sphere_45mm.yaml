# A 45 mm sphere (issue 26).
#
# Assumed, as for the catalogue objects (models/objects/*.yaml): the mass (a
# printed ball of that size); the tag (id 21, not a catalogue id; 12 mm, a flat
# square at the sphere's pole towards the palm camera); the grasp offset: z
# puts the far pole at about 124 mm, just beyond the straight fingertips, and
# y its side towards the fingers at about 24 mm. The format:
# ijpf_drake/sim/objects.py and models/objects/README.md.
sphere_45mm:
  shape: !Sphere {radius: 0.0225}
  mass: 0.04
  friction: 0.6
  color: [0.9, 0.45, 0.1, 1.0]
  tag: {id: 21, size: 0.012, position: [0.0, 0.0, -0.0225]}
  grasp: {offset: [0.0, 0.0015, 0.1015]}
