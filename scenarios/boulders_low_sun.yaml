# yaml-language-server: $schema=./scenario.schema.json
# boulders_low_sun.yaml: the hard case of the HDA. A boulder field denser than
# hazardous.yaml's zone (rock abundance k = 0.12 everywhere, 0.25 within 60 m of the
# ILS) under a low sun (15 deg; 10 to 20 deg in campaigns) from the side: long shadows
# cover much of the frame and break the free ground into pieces, so perfect perception
# and the network alike must find sites between shadows. A single 1.5 m boulder sits on
# the ILS: flying there blind fails. Compare with
# `lander mc scenarios/boulders_low_sun.yaml -n 30 --selectors ils,oracle,perfect_perception,hda`.
name: boulders_low_sun
seed: 1
terrain:
  rms_slope_deg: 4.0
  rocks:
    abundance_k: 0.12
  zone:
    centre_m: [0.0, 0.0]
    radius_m: 60.0
    rock_abundance_k: 0.25
    crater_density_scale: 1.0
  placed_rocks:
    - {x_m: 0.0, y_m: 0.0, diameter_m: 1.5}
lighting:
  sun_elevation_deg: 15.0
  sun_azimuth_deg: 90.0
camera:
  width_px: 1024
  height_px: 768
hda:
  selector: hda
  detector: network
  # Two image terms in the site cost J beside the paper's three: the shading spread and
  # the dark share of the site's disc (README, "Why top sites fail"; 0 and 0: the paper's J).
  shading_weight: 0.5
  dark_weight: 0.5
dispersions:
  terrain_seed: per_run
  position_sigma_m: [5.0, 5.0, 5.0]
  velocity_sigma_mps: [0.2, 0.2, 0.2]
  nav_position_bias_sigma_m: 0.3
  sun_azimuth_deg: [70.0, 110.0]
  sun_elevation_deg: [10.0, 20.0]
