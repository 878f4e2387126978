# Layout A (training; paper Table 7): single-side straight dock, open channel, low obstacle
# complexity, Task-1 target fully visible. Corridor clearance 12 m: the red/green channel-gate
# buoys 24 m along the route to the magenta marker stand 12 m apart (footprint to footprint).
name: A
summary: Single-side straight dock along the west, open channel to the east, container terminal north.
corridor_clearance_m: 12.0
dock_topology: single-side straight dock
obstacle_complexity: low
target_placement: open channel, fully visible
water_bounds: [[-30, -15], [48, -15], [48, 128], [-30, 128]]
start: {east: 0.0, north: 0.0, position_jitter_m: 1.0, heading_jitter_deg: 4.0}
reference_route: [[0.0, 0.0], [12.77, 34.62]]
placement_jitter_m: 0.5
structures:
  - {id: quay_west, kind: quay, polygon: [[-42, -20], [-30, -20], [-30, 140], [-42, 140]], height_m: 2.4, colour: grey}
  - {id: terminal_west, kind: land, polygon: [[-120, -20], [-42, -20], [-42, 140], [-120, 140]], height_m: 3.0, colour: grey}
  - {id: warehouse_west, kind: land, polygon: [[-70, 20], [-48, 20], [-48, 70], [-70, 70]], height_m: 11.0, colour: blue}
  - {id: quay_north, kind: quay, polygon: [[-42, 128], [60, 128], [60, 140], [-42, 140]], height_m: 2.4, colour: grey}
  - {id: terminal_north, kind: land, polygon: [[-42, 140], [90, 140], [90, 190], [-42, 190]], height_m: 3.0, colour: grey}
  - {id: shed_north, kind: land, polygon: [[20, 150], [70, 150], [70, 170], [20, 170]], height_m: 14.0, colour: white}
  - {id: breakwater_east, kind: breakwater, polygon: [[48, 40], [54, 40], [54, 140], [48, 140]], height_m: 1.8, colour: grey}
objects:
  # --- task targets (all three share the scene; the task picks the instructed one)
  - {id: magenta_floating_marker, category: floating_marker, colour: magenta, east: 14.0, north: 38.0, role: target_candidate, target_of_task: 1}
  - {id: large_green_buoy, category: buoy, colour: green, size_m: 1.8, height_m: 3.8, east: -3.0, north: 46.0, role: target_candidate, target_of_task: 2}
  - {id: yellow_patrol_boat, category: patrol_boat, colour: yellow, east: -17.0, north: 41.0, heading_deg: 10, role: target_candidate, target_of_task: 3}
  # --- channel gate (port-hand red, starboard-hand green), fixed: it defines the clearance
  - {id: gate_red_buoy, category: buoy, colour: red, east: 2.1, north: 24.8, jitter_m: 0.0}
  - {id: gate_green_buoy, category: buoy, colour: green, east: 14.49, north: 20.24, jitter_m: 0.0}
  # --- red buoy-like markers near the magenta marker (Task 1 context)
  - {id: red_buoy_1, category: buoy, colour: red, east: 22.0, north: 33.0}
  - {id: red_buoy_2, category: buoy, colour: red, east: 22.5, north: 46.0}
  # --- small green buoys around the large one (Task 2 context)
  - {id: small_green_buoy_1, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -9.5, north: 50.0}
  - {id: small_green_buoy_2, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: 3.5, north: 52.0}
  # --- other vessel types around the patrol boat (Task 3 context)
  - {id: red_tugboat, category: tugboat, colour: red, east: -27.4, north: 30.0, heading_deg: 90}
  - {id: grey_cargo_ship, category: cargo_ship, colour: grey, east: -25.8, north: 104.0, heading_deg: 90}
  - {id: blue_container_ship, category: container_ship, colour: blue, east: 10.0, north: 123.8, heading_deg: 0}
  # --- channel clutter
  - {id: safe_water_mark_1, category: safe_water_mark, colour: red, east: 30.0, north: 70.0}
  - {id: white_cylinder_marker, category: cylinder_marker, colour: white, east: 36.0, north: 24.0}
  # --- traffic
  - {id: black_tanker, category: tanker, colour: black, east: 6.0, north: 104.0, role: traffic, route: [[6.0, 104.0], [22.0, 104.0]], speed_mps: 1.2}
