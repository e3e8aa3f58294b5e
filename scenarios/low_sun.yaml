# yaml-language-server: $schema=./scenario.schema.json
# low_sun.yaml: the nominal terrain under a low sun (8 deg above the horizon, from +y).
# Every rock and crater rim throws a long shadow (a rock 0.5 m tall, 1 m wide: to 3.6 m
# from its centre), so shadow is the largest hazard class of the truth labels (seed 1:
# 12 % of the fine terrain, against 0.2 % under nominal.yaml's 30 deg sun), the case
# where the paper's shadow class matters most. Approach and selector as in nominal.yaml
# (the HDA pipeline with the hazard network).
name: low_sun
seed: 1
terrain:
  rms_slope_deg: 4.0
  rocks:
    abundance_k: 0.05
lighting:
  sun_elevation_deg: 8.0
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
# Monte Carlo (`lander mc`) draws these per run; a single `lander run` flies the nominal.
dispersions:
  terrain_seed: per_run
  position_sigma_m: [5.0, 5.0, 5.0]
  velocity_sigma_mps: [0.2, 0.2, 0.2]
  nav_position_bias_sigma_m: 0.3
  sun_azimuth_deg: [70.0, 110.0]
