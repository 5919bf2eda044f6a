name: obstacle_avoidance
description: Fly a path through a known obstacle (coupled 3D hybrid MPC, P_s = P_w
  minus P_o), then dock.
seed: 1
duration_s: 20
world:
  wall:
    x_m: 2.8
  obstacles:
  - center:
    - 0.6
    - 0.0
    - 1.0
    half_size:
    - 0.1
    - 0.1
    - 0.1
    guard_margin_m: 0.35
start:
  pos:
  - 0.0
  - 0.0
  - 1.0
mission:
  dock:
    via:
    - - 0.6
      - 0.0
      - 1.0
    - - 1.5
      - 0.0
      - 1.6
    via_speed_m_s: 0.3
    settle_s: 1.0
    approach_speed_m_s: 0.25
    push_past_m: 0.05
controller: hybrid-online
clock:
  startup_timeout_s: 180
checks:
- type: no_penetration
  bound_m: 0.0
- type: contact_established
  before_s: 16
- type: contact_speed
  max_m_s: 0.3
- type: docked_for
  min_s: 3
- type: final_position
  tol_m: 0.1
  over_s: 1.0
- type: max_tilt
  bound_deg: 20
- type: max_pitch_in_contact
- type: deadline_misses
  max: 0
- type: min_force_in_contact
  bound_n: 0.2
  settle_s: 0.0
