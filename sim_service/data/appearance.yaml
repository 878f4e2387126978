# Colour palette, per-category default dimensions and per-episode randomisation ranges.
# Colours are sRGB 0..255 body colours before lighting and haze. Magenta and red differ in hue
# (blue channel), so a pixel-based detector can tell them apart under any sun.
colours:
  magenta: [226, 38, 196]
  red: [204, 34, 34]
  green: [28, 150, 62]
  yellow: [242, 202, 28]
  white: [236, 236, 230]
  black: [36, 36, 40]
  blue: [36, 82, 172]
  orange: [236, 122, 30]
  grey: [132, 134, 138]

# size_m: largest horizontal extent (diameter / length); width_m: beam (vessels);
# height_m: top above the water; standoff_m: success radius from the footprint boundary.
categories:
  buoy: {size_m: 1.2, height_m: 2.6, standoff_m: 3.0}
  floating_marker: {size_m: 1.2, height_m: 1.0, standoff_m: 3.0}
  cylinder_marker: {size_m: 1.0, height_m: 1.6, standoff_m: 3.0}
  safe_water_mark: {size_m: 1.4, height_m: 3.2, standoff_m: 3.0}
  patrol_boat: {size_m: 10.0, width_m: 2.6, height_m: 3.8, standoff_m: 4.0}
  tugboat: {size_m: 10.0, width_m: 4.8, height_m: 6.2, standoff_m: 5.0}
  container_ship: {size_m: 42.0, width_m: 8.0, height_m: 13.0, standoff_m: 8.0}
  cargo_ship: {size_m: 40.0, width_m: 8.0, height_m: 12.0, standoff_m: 8.0}
  tanker: {size_m: 46.0, width_m: 8.5, height_m: 11.0, standoff_m: 8.0}

randomisation:
  sun_azimuth_deg: [0.0, 360.0]
  sun_elevation_deg: [10.0, 50.0]
  wave_amplitude_m: [0.04, 0.22]
  wave_direction_deg: [0.0, 360.0]
  haze_density_per_m: [0.0015, 0.005]
  traffic_speed_jitter: 0.15
