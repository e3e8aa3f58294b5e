# hazardous.yaml: a dangerous landing zone around the ILS.
# Rock abundance k = 0.15 (Golombek-Rapp: a rock field near a fresh crater) and a
# crater field three times the VIPER spec density; a 1.5 m boulder sits at the ILS, so
# a blind landing there fails. Sun 30 deg. The oracle (truth) and the HDA must divert.
name: hazardous
seed: 1
terrain:
  rms_slope_deg: 5.0
  rocks:
    abundance_k: 0.15
  craters:
    density_scale: 3.0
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
  detector: labels
