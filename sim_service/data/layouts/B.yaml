# Layout B (held out; paper Table 7): right-side modified pier (an L-headed pier from the east
# shore), offset target and a changed approach route, medium obstacle complexity. Corridor
# clearance 10 m: between the red gate buoy and the west face of the pier head.
name: B
summary: L-headed pier from the east shore; the route passes west of the pier head, then bears right.
corridor_clearance_m: 10.0
dock_topology: right-side modified pier
obstacle_complexity: medium
target_placement: offset target, changed approach route
water_bounds: [[-32, -15], [46, -15], [46, 128], [-32, 128]]
start: {east: 0.0, north: 0.0, position_jitter_m: 1.0, heading_jitter_deg: 4.0}
reference_route: [[0.0, 0.0], [4.7, 22.0], [6.0, 35.0], [9.2, 42.4]]
placement_jitter_m: 0.5
structures:
  - {id: pier_east, kind: pier, polygon: [[46, 16], [14, 16], [14, 12], [10, 12], [10, 30], [14, 30], [14, 20], [46, 20]], height_m: 1.2, colour: grey}
  - {id: quay_east, kind: quay, polygon: [[46, -20], [58, -20], [58, 140], [46, 140]], height_m: 2.4, colour: grey}
  - {id: land_east, kind: land, polygon: [[58, -20], [130, -20], [130, 140], [58, 140]], height_m: 3.0, colour: grey}
  - {id: warehouse_east, kind: land, polygon: [[64, 30], [90, 30], [90, 90], [64, 90]], height_m: 12.0, colour: orange}
  - {id: quay_west, kind: quay, polygon: [[-44, -20], [-32, -20], [-32, 140], [-44, 140]], height_m: 2.4, colour: grey}
  - {id: terminal_west, kind: land, polygon: [[-120, -20], [-44, -20], [-44, 140], [-120, 140]], height_m: 3.0, colour: grey}
  - {id: quay_north, kind: quay, polygon: [[-44, 128], [58, 128], [58, 140], [-44, 140]], height_m: 2.4, colour: grey}
  - {id: terminal_north, kind: land, polygon: [[-44, 140], [90, 140], [90, 190], [-44, 190]], height_m: 3.0, colour: grey}
  - {id: shed_north, kind: land, polygon: [[-30, 150], [20, 150], [20, 172], [-30, 172]], height_m: 15.0, colour: white}
objects:
  - {id: magenta_floating_marker, category: floating_marker, colour: magenta, east: 10.5, north: 46.0, role: target_candidate, target_of_task: 1}
  - {id: large_green_buoy, category: buoy, colour: green, size_m: 1.8, height_m: 3.8, east: -10.0, north: 44.0, role: target_candidate, target_of_task: 2}
  - {id: yellow_patrol_boat, category: patrol_boat, colour: yellow, east: -20.0, north: 38.0, heading_deg: -20, role: target_candidate, target_of_task: 3}
  - {id: gate_red_buoy, category: buoy, colour: red, east: -0.6, north: 22.0, jitter_m: 0.0}
  - {id: red_buoy_1, category: buoy, colour: red, east: 18.0, north: 50.0}
  - {id: red_buoy_2, category: buoy, colour: red, east: 4.0, north: 53.0}
  - {id: red_buoy_3, category: buoy, colour: red, east: 24.0, north: 36.0}
  - {id: small_green_buoy_1, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -14.0, north: 52.0}
  - {id: small_green_buoy_2, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -4.5, north: 51.0}
  - {id: small_green_buoy_3, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -2.0, north: 33.0}
  - {id: red_tugboat, category: tugboat, colour: red, east: -29.4, north: 62.0, heading_deg: 90}
  - {id: white_patrol_boat, category: patrol_boat, colour: white, east: 30.0, north: 23.0, heading_deg: 180}
  - {id: grey_cargo_ship, category: cargo_ship, colour: grey, east: -27.8, north: 96.0, heading_deg: 90}
  - {id: blue_container_ship, category: container_ship, colour: blue, east: 20.0, north: 123.8, heading_deg: 180}
  - {id: white_cylinder_marker, category: cylinder_marker, colour: white, east: 30.0, north: 60.0}
  - {id: safe_water_mark_1, category: safe_water_mark, colour: red, east: 25.0, north: 80.0}
  - {id: black_tugboat, category: tugboat, colour: black, east: 10.0, north: 100.0, role: traffic, route: [[-6.0, 100.0], [30.0, 100.0], [30.0, 106.0], [-6.0, 106.0]], speed_mps: 1.5}
