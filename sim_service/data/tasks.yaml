# The three target-reaching tasks (paper Table 4) and their instruction wordings (Table 5).
# Every layout marks one object per task with `target_of_task`; its category and colour must match.
tasks:
  1:
    name: magenta floating marker
    category: floating_marker
    colour: magenta
    instructions:
      seen: Go to the magenta target point.
      synonym: Head to the pink-purple target point.
      attribute: Go to the bright magenta point marker.
      context: Ignore the boats and move to the magenta point.
      long: Please move forward through the scene and stop when you reach the magenta target point.
  2:
    name: large green buoy
    category: buoy
    colour: green
    instructions:
      seen: Go to the larger green buoy.
      synonym: Go to the emerald buoy.
      attribute: Go to the larger green buoy floating on the water.
      context: Go to the largest green buoy instead of the small one.
      long: Please navigate across the water and stop at the largest green buoy.
  3:
    name: yellow patrol boat
    category: patrol_boat
    colour: yellow
    instructions:
      seen: Navigate to the yellow patrol boat.
      synonym: Head to the yellow maritime patrol boat.
      attribute: Go to the bright yellow patrol boat.
      context: Move toward the yellow vessel, not the magenta point.
      long: I want you to approach the yellow patrol boat as the final destination in this scene.
