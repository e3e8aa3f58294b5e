# yaml-language-server: $schema=./scenario.schema.json
# nominal.yaml: the reference approach geometry of the source paper.
# The lander starts 400 m up and 400 m before the intended landing site (ILS) along the
# ground track (566 m slant range), camera canted 45 deg onto the ILS (1024 x 768 px,
# the paper's intrinsics scaled), moving at the default (7, 4, -7) m/s: 9.9 m/s down
# its line of sight plus 4 m/s cross-track (+y), so that structure from motion sees
# parallax at the ILS (README, "Cross-track approach velocity").
# Moderate hazards: rock abundance k = 0.05 (Golombek-Rapp), the VIPER crater
# size-frequency distribution, sun 30 deg above the horizon, from the side (+y) so
# that shadows fall across the image.
# Selector: the HDA pipeline with the paper's hazard network (hda/models/hazard_mnv2.onnx)
# and the distance-transform site finder, on 3 frames over the 5 s imaging window; try
# `--set hda.selector=perfect_perception` (the same pipeline on the truth labels),
# `--set hda.selector=oracle` or `--set hda.detector=classical`.
name: nominal
seed: 1
terrain:
  rms_slope_deg: 4.0
  rocks:
    abundance_k: 0.05
  craters:
    density_scale: 1.0
lighting:
  sun_elevation_deg: 30.0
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
  n_frames: 3
  imaging_window_s: 5.0
# Monte Carlo (`lander mc`) draws these per run; a single `lander run` flies the nominal.
dispersions:
  terrain_seed: per_run
  position_sigma_m: [5.0, 5.0, 5.0]
  velocity_sigma_mps: [0.2, 0.2, 0.2]
  nav_position_bias_sigma_m: 0.3
  sun_azimuth_deg: [70.0, 110.0]
