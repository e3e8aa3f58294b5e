# yaml-language-server: $schema=./scenario.schema.json
# paper.yaml: the source paper's system as it was flown there. Its camera (2592 x 1944 px,
# f = 7363.6 px, canted 45 deg onto the ILS from 400 m up and 400 m before it), the
# hazard network at the paper's input (the frame resized to a 1024 px long side), the
# structure from motion on the full-resolution frames, and the paper's quadtree, its
# free leaves merged into regions before the VFDE check ('quadtree_regions': a single
# quadtree's free cell must be a whole aligned quadrant, which rendered frames almost
# never offer). Terrain, sun and approach as in hazardous.yaml, a boulder on the ILS.
# `--set hda.site_finder=distance` compares the distance transform; `--set
# hda.site_finder=quadtree --set hda.second_looks=[]` is the paper's strict finder;
# `--set hda.model_path=hda/models/full_res/hazard_mnv2.onnx` flies the network trained at
# this camera on the full frame instead (hda/models/full_res/MODEL_CARD.md).
name: paper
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
  width_px: 2592
  height_px: 1944
  cant_deg: 45.0
hda:
  selector: hda
  detector: network
  # Two image terms in the site cost J beside the paper's three: the shading spread and
  # the dark share of the site's disc (README, "Why top sites fail"; 0 and 0: the paper's J).
  shading_weight: 0.5
  dark_weight: 0.5
  network_full_resolution: false
  site_finder: quadtree_regions
dispersions:
  terrain_seed: per_run
  position_sigma_m: [5.0, 5.0, 5.0]
  velocity_sigma_mps: [0.2, 0.2, 0.2]
  nav_position_bias_sigma_m: 0.3
  sun_azimuth_deg: [70.0, 110.0]
