name: dock_wall_can
description: Dock on a flat wall from 1.5 m with tactile over CAN (python-can udp_multicast
  + DBC).
seed: 1
duration_s: 16
world:
  wall:
    x_m: 2.312
start:
  pos:
  - 0.5
  - 0.0
  - 1.0
mission:
  dock:
    approach_speed_m_s: 0.25
    push_past_m: 0.05
    settle_s: 1.0
controller: hybrid-online
links:
  route:
    tactile: can
  can:
    interface: udp_multicast
    channel: ff01::1:aeb1
    port: 0
checks:
- type: contact_established
  before_s: 9
- type: contact_speed
  max_m_s: 0.3
- type: docked_for
  min_s: 5
- type: min_force_in_contact
  bound_n: 0.2
  settle_s: 0.0
- type: max_pitch_in_contact
  bound_rad: 0.2617993877991494
- type: max_tilt
  bound_deg: 20
- type: deadline_misses
  max: 0
- type: no_stale_contact_claim
  max_age_s: 0.05
clock:
  startup_timeout_s: 180
