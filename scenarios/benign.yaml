# yaml-language-server: $schema=./scenario.schema.json
# benign.yaml: an easy landing zone, for checking the loop itself.
# Gentle relief (RMS slope 2 deg), few rocks (k = 0.01), a sparse crater field (0.2 x
# the VIPER density) and no procedural rock or crater within 15 m of the ILS; high sun
# (45 deg, from +y). The default approach, as in nominal.yaml. The blind `ils` selector
# should land safely here.
name: benign
seed: 1
terrain:
  rms_slope_deg: 2.0
  clear_radius_m: 15.0
  rocks:
    abundance_k: 0.01
  craters:
    density_scale: 0.2
lighting:
  sun_elevation_deg: 45.0
  sun_azimuth_deg: 90.0
camera:
  width_px: 1024
  height_px: 768
hda:
  selector: ils
# Monte Carlo (`lander mc`) draws these per run; a single `lander run` flies the nominal.
dispersions:
  terrain_seed: per_run
  position_sigma_m: [5.0, 5.0, 5.0]
  velocity_sigma_mps: [0.2, 0.2, 0.2]
  nav_position_bias_sigma_m: 0.3
  sun_azimuth_deg: [70.0, 110.0]
