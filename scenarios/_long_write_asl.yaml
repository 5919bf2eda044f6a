name: write_asl
description: Dock and write ASL on the wall in contact (30 cm letters).
seed: 4
duration_s: 66
world:
  wall:
    x_m: 2.312
start:
  pos:
  - 0.5
  - 0.36
  - 1.15
mission:
  write:
    text: ASL
    origin:
    - 0.45
    - 0.85
    height_m: 0.3
    speed_m_s: 0.06
    force_n: 0.5
    dock:
      approach_speed_m_s: 0.25
      push_past_m: 0.05
      settle_s: 1.0
controller: hybrid-online
checks:
- type: contact_established
  before_s: 9
- type: ink_rmse
  bound_m: 0.02
  cover_m: 0.03
  min_coverage: 0.9
- type: tracking_rmse
  axes:
  - y
  - z
  bound_m: 0.03
- type: contact_fraction
  min: 0.99
- type: no_rebound
  max_gap_m: 0.01
- type: min_force_in_contact
  bound_n: 0.2
  settle_s: 0.0
- type: max_pitch_in_contact
- type: deadline_misses
  max: 0
clock:
  startup_timeout_s: 180
