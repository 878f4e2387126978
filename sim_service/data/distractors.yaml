# Exp-3 distractors (paper Table 6), added near the instructed target.
# lateral_m: metres to the right of the start-to-target line of sight; depth_m: metres beyond the
# target along it (negative: nearer). heading_rel_deg: heading relative to that line of sight
# (0: pointing away from the start; -90: pointing to the right, broadside to the camera).
# No distractor's stand-off region may come within world.APPROACH_CLEARANCE_M (plus the start zone's
# jitter) of the direct approach to the target: entering it ends an episode as wrong_target.
tasks:
  1:
    colour: {category: floating_marker, colour: red, lateral_m: 5.0, depth_m: 2.0}
    shape: {category: cylinder_marker, colour: magenta, lateral_m: -5.0, depth_m: 1.0}
    semantic: {category: buoy, colour: magenta, lateral_m: 1.5, depth_m: 8.0}
  2:
    colour: {category: buoy, colour: yellow, size_m: 1.8, height_m: 3.8, lateral_m: 5.5, depth_m: 1.5}
    shape: {category: floating_marker, colour: green, size_m: 1.8, height_m: 1.5, lateral_m: -5.0, depth_m: 2.0}
    semantic: {category: buoy, colour: green, size_m: 0.9, height_m: 1.8, lateral_m: 7.0, depth_m: -6.0}
  3:
    colour: {category: patrol_boat, colour: red, lateral_m: 12.5, depth_m: -6.0, heading_rel_deg: -80}
    shape: {category: tugboat, colour: yellow, lateral_m: 3.0, depth_m: 10.0, heading_rel_deg: -100}
    semantic: {category: container_ship, colour: yellow, lateral_m: 30.0, depth_m: 30.0, heading_rel_deg: -90}
