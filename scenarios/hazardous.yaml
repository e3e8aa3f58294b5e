# yaml-language-server: $schema=./scenario.schema.json
# hazardous.yaml: a dangerous landing zone around the ILS.
# Within 40 m of the ILS: rock abundance k = 0.15 (Golombek-Rapp: a blocky field, as
# near a fresh crater) and three times the VIPER crater density; beyond it, nominal
# terrain (k = 0.05). A boulder 1.5 m wide (0.75 m tall) sits on the ILS, so a blind
# landing there fails. Sun 30 deg, from +y; the default approach, as in nominal.yaml.
# The oracle (truth) and the HDA (the hazard network; `perfect_perception` for the truth
# labels) must divert to a safe site.
name: hazardous
seed: 1
terrain:
  rms_slope_deg: 4.0
  rocks:
    abundance_k: 0.05
  zone:
    centre_m: [0.0, 0.0]
    radius_m: 40.0
    rock_abundance_k: 0.15
    crater_density_scale: 3.0
  placed_rocks:
    - {x_m: 0.0, y_m: 0.0, diameter_m: 1.5}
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
# Monte Carlo (`lander mc`) draws these per run; a single `lander run` flies the nominal.
dispersions:
  terrain_seed: per_run
  position_sigma_m: [5.0, 5.0, 5.0]
  velocity_sigma_mps: [0.2, 0.2, 0.2]
  nav_position_bias_sigma_m: 0.3
  sun_azimuth_deg: [70.0, 110.0]
