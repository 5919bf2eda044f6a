name: rebound
description: A gust throws the vehicle at the wall; it bounces off, comes back and
  docks.
seed: 6
duration_s: 12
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
faults:
- name: gust_into_wall
  target: world
  type: gust
  params:
    force_n:
    - 3.0
    - 0.0
    - 0.0
    rise_s: 0.02
  trigger:
    kind: distance
    below_m: 0.15
  end:
    kind: contact
checks:
- type: fault_took_effect
  fault: gust_into_wall
- type: contact_speed
  max_m_s: 1.5
- type: rebounded
  min_gap_m: 0.01
- type: docked_for
  min_s: 3
- type: max_pitch_in_contact
- type: deadline_misses
  max: 0
- type: min_force_in_contact
  bound_n: 0.2
  settle_s: 0.0
clock:
  startup_timeout_s: 180
