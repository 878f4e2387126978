# Layout C (held out; paper Table 7): bilateral narrow passage near a berth, high obstacle
# complexity, target near the berth with a constrained approach. Corridor clearance 7 m: a finger
# pier (left) and a berth platform (right) run 16 m along the route, 7 m apart.
name: C
summary: Narrow passage between a finger pier and a berth with a moored tug; dense clutter.
corridor_clearance_m: 7.0
dock_topology: bilateral narrow passage
obstacle_complexity: high
target_placement: near berth, constrained approach
water_bounds: [[-32, -15], [46, -15], [46, 128], [-32, 128]]
start: {east: 0.0, north: 0.0, position_jitter_m: 0.8, heading_jitter_deg: 4.0}
reference_route: [[0.0, 0.0], [14.66, 36.66]]
placement_jitter_m: 0.4
structures:
  - {id: finger_pier_left, kind: pier, polygon: [[1.95, 14.3], [7.89, 29.15], [5.11, 30.27], [-0.84, 15.41]], height_m: 0.8, colour: grey}
  - {id: berth_right, kind: berth, polygon: [[8.45, 11.7], [11.23, 10.58], [17.18, 25.44], [14.39, 26.55]], height_m: 1.0, colour: grey}
  - {id: quay_east, kind: quay, polygon: [[46, -20], [58, -20], [58, 140], [46, 140]], height_m: 2.4, colour: grey}
  - {id: land_east, kind: land, polygon: [[58, -20], [130, -20], [130, 140], [58, 140]], height_m: 3.0, colour: grey}
  - {id: quay_west, kind: quay, polygon: [[-44, -20], [-32, -20], [-32, 140], [-44, 140]], height_m: 2.4, colour: grey}
  - {id: terminal_west, kind: land, polygon: [[-120, -20], [-44, -20], [-44, 140], [-120, 140]], height_m: 3.0, colour: grey}
  - {id: warehouse_west, kind: land, polygon: [[-80, 40], [-52, 40], [-52, 100], [-80, 100]], height_m: 12.0, colour: white}
  - {id: quay_north, kind: quay, polygon: [[-44, 128], [58, 128], [58, 140], [-44, 140]], height_m: 2.4, colour: grey}
  - {id: terminal_north, kind: land, polygon: [[-44, 140], [90, 140], [90, 190], [-44, 190]], height_m: 3.0, colour: grey}
objects:
  - {id: magenta_floating_marker, category: floating_marker, colour: magenta, east: 16.0, north: 40.0, role: target_candidate, target_of_task: 1, jitter_m: 0.3}
  - {id: large_green_buoy, category: buoy, colour: green, size_m: 1.8, height_m: 3.8, east: -6.0, north: 44.0, role: target_candidate, target_of_task: 2}
  - {id: yellow_patrol_boat, category: patrol_boat, colour: yellow, east: -22.0, north: 38.0, heading_deg: 15, role: target_candidate, target_of_task: 3}
  # moored at the berth's outer side, and more berth traffic behind the target
  - {id: red_tugboat, category: tugboat, colour: red, east: 18.0, north: 16.0, heading_deg: 68.2}
  - {id: white_patrol_boat, category: patrol_boat, colour: white, east: 27.0, north: 36.0, heading_deg: 68.2}
  - {id: red_buoy_1, category: buoy, colour: red, east: 21.5, north: 44.0}
  - {id: red_buoy_2, category: buoy, colour: red, east: 12.0, north: 48.0}
  - {id: red_buoy_3, category: buoy, colour: red, east: 4.0, north: 37.0}
  - {id: small_green_buoy_1, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -12.0, north: 48.0}
  - {id: small_green_buoy_2, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: 0.0, north: 52.0}
  - {id: small_green_buoy_3, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -8.0, north: 30.0}
  - {id: white_cylinder_marker, category: cylinder_marker, colour: white, east: -14.0, north: 22.0}
  - {id: safe_water_mark_1, category: safe_water_mark, colour: red, east: 6.0, north: 70.0}
  - {id: black_tugboat, category: tugboat, colour: black, east: 43.4, north: 50.0, heading_deg: 90}
  - {id: grey_cargo_ship, category: cargo_ship, colour: grey, east: -27.8, north: 98.0, heading_deg: 90}
  - {id: blue_container_ship, category: container_ship, colour: blue, east: 8.0, north: 123.8, heading_deg: 0}
  - {id: orange_tanker, category: tanker, colour: orange, east: 41.5, north: 90.0, heading_deg: -90}
  - {id: white_patrol_traffic, category: patrol_boat, colour: white, east: 0.0, north: 104.0, role: traffic, route: [[-14.0, 104.0], [28.0, 104.0], [28.0, 112.0], [-14.0, 112.0]], speed_mps: 2.0}
