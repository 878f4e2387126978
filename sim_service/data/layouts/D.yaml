# Layout D (held out; paper Table 7): multi-region open basin with a long-range approach,
# medium obstacle complexity. Corridor clearance 15 m: the channel-gate buoys 30 m along the
# route stand 15 m apart. Regions: west berths, an east pier with moored vessels, a north terminal.
name: D
summary: Wide basin with west berths, an east pier and a north terminal; targets 50-60 m away.
corridor_clearance_m: 15.0
dock_topology: multi-region open basin
obstacle_complexity: medium
target_placement: open basin, long-range approach
water_bounds: [[-45, -15], [70, -15], [70, 165], [-45, 165]]
start: {east: 0.0, north: 0.0, position_jitter_m: 1.2, heading_jitter_deg: 4.0}
reference_route: [[0.0, 0.0], [16.86, 51.51]]
placement_jitter_m: 0.6
structures:
  - {id: quay_west, kind: quay, polygon: [[-57, -20], [-45, -20], [-45, 175], [-57, 175]], height_m: 2.4, colour: grey}
  - {id: terminal_west, kind: land, polygon: [[-140, -20], [-57, -20], [-57, 175], [-140, 175]], height_m: 3.0, colour: grey}
  - {id: berth_west, kind: berth, polygon: [[-45, 76], [-33, 76], [-33, 80], [-45, 80]], height_m: 1.2, colour: grey}
  - {id: pier_east, kind: pier, polygon: [[70, 70], [42, 70], [42, 75], [70, 75]], height_m: 1.4, colour: grey}
  - {id: quay_east, kind: quay, polygon: [[70, -20], [82, -20], [82, 175], [70, 175]], height_m: 2.4, colour: grey}
  - {id: land_east, kind: land, polygon: [[82, -20], [150, -20], [150, 175], [82, 175]], height_m: 3.0, colour: grey}
  - {id: warehouse_east, kind: land, polygon: [[90, 40], [120, 40], [120, 110], [90, 110]], height_m: 13.0, colour: blue}
  - {id: quay_north, kind: quay, polygon: [[-57, 165], [82, 165], [82, 177], [-57, 177]], height_m: 2.4, colour: grey}
  - {id: terminal_north, kind: land, polygon: [[-57, 177], [150, 177], [150, 230], [-57, 230]], height_m: 3.0, colour: grey}
  - {id: shed_north, kind: land, polygon: [[-10, 186], [50, 186], [50, 206], [-10, 206]], height_m: 16.0, colour: white}
objects:
  - {id: magenta_floating_marker, category: floating_marker, colour: magenta, east: 18.0, north: 55.0, role: target_candidate, target_of_task: 1}
  - {id: large_green_buoy, category: buoy, colour: green, size_m: 1.8, height_m: 3.8, east: -6.0, north: 52.0, role: target_candidate, target_of_task: 2}
  - {id: yellow_patrol_boat, category: patrol_boat, colour: yellow, east: -26.0, north: 50.0, heading_deg: 0, role: target_candidate, target_of_task: 3}
  - {id: gate_red_buoy, category: buoy, colour: red, east: 1.54, north: 31.06, jitter_m: 0.0}
  - {id: gate_green_buoy, category: buoy, colour: green, east: 17.12, north: 25.96, jitter_m: 0.0}
  - {id: red_buoy_1, category: buoy, colour: red, east: 26.0, north: 58.0}
  - {id: red_buoy_2, category: buoy, colour: red, east: 12.0, north: 64.0}
  - {id: small_green_buoy_1, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: -12.0, north: 57.0}
  - {id: small_green_buoy_2, category: buoy, colour: green, size_m: 0.9, height_m: 1.8, east: 1.0, north: 60.0}
  - {id: red_tugboat, category: tugboat, colour: red, east: -37.0, north: 73.0, heading_deg: 0}
  - {id: grey_cargo_ship, category: cargo_ship, colour: grey, east: -40.8, north: 110.0, heading_deg: 90}
  - {id: black_tanker, category: tanker, colour: black, east: 44.0, north: 90.0, heading_deg: 180}
  - {id: white_patrol_boat, category: patrol_boat, colour: white, east: 54.0, north: 64.0, heading_deg: 180}
  - {id: blue_container_ship, category: container_ship, colour: blue, east: 10.0, north: 160.8, heading_deg: 0}
  - {id: safe_water_mark_1, category: safe_water_mark, colour: red, east: 30.0, north: 100.0}
  - {id: white_cylinder_marker, category: cylinder_marker, colour: white, east: -20.0, north: 25.0}
  - {id: orange_tugboat, category: tugboat, colour: orange, east: 0.0, north: 130.0, role: traffic, route: [[-20.0, 128.0], [40.0, 128.0], [40.0, 136.0], [-20.0, 136.0]], speed_mps: 1.8}
