# The paper's Fig. 3: dock, then a raster scan of a 1.0 m x 0.6 m wall area in contact.
name: wall_scan
description: Dock on a flat wall and scan a 1.0 m x 0.6 m area in contact, pressing 0.5 N.
seed: 3
duration_s: 70
world:
  wall: {x_m: 2.312}
start: {pos: [0.5, 0.5, 1.3]}
mission:
  scan:
    dock: {approach_speed_m_s: 0.25, push_past_m: 0.05, settle_s: 1.0}
    y_m: [0.5, -0.5]
    z_m: [1.3, 0.7]
    line_spacing_m: 0.15
    speed_m_s: 0.12
    force_n: 0.5
controller: hybrid-online
checks:
  - {type: contact_established, before_s: 9}
  - {type: contact_speed, max_m_s: 0.3}
  - {type: tracking_rmse, axes: [y, z], bound_m: 0.03}
  - {type: contact_fraction, min: 0.99}
  - {type: no_rebound, max_gap_m: 0.01}
  - {type: min_force_in_contact, bound_n: 0.2, settle_s: 0.0}
  - {type: max_pitch_in_contact}
  - {type: ink_rmse, bound_m: 0.03, cover_m: 0.03, min_coverage: 0.9}
  - {type: deadline_misses, max: 0}
