name: pipe_wall_slide
description: Dock on a pipe-wall and slide 0.5 m down the valley between two tubes
  in contact.
seed: 5
duration_s: 22
world:
  wall: null
  pipe_wall:
    x_m: 2.312
    tube_radius_m: 0.03
    pitch_m: 0.065
    count: 9
    friction: 0.4
start:
  pos:
  - 0.5
  - 0.0325
  - 1.292
mission:
  slide:
    waypoints:
    - - 0.0325
      - 1.25
    - - 0.0325
      - 0.75
    speed_m_s: 0.06
    force_n: 0.6
    dock:
      approach_speed_m_s: 0.25
      push_past_m: 0.05
      settle_s: 1.0
controller: hybrid-online
checks:
- type: contact_established
  before_s: 9
- type: contact_fraction
  min: 0.9
- type: tracking_rmse
  axes:
  - y
  - z
  bound_m: 0.03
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
