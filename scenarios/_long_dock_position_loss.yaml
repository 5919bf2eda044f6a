name: dock_position_loss
description: Dock on a flat wall with mocap off for the last 0.4 m, until contact.
seed: 1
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
- name: mocap_blackout
  target: mocap
  type: false
  trigger:
    kind: distance
    below_m: 0.4
  end:
    kind: contact
checks:
- type: fault_took_effect
  fault: mocap_blackout
- type: estimator_error
  fault: mocap_blackout
  bound_m: 0.03
- type: docked_within
  fault: mocap_blackout
  after: start
  within_s: 3.0
- type: no_rebound
  max_gap_m: 0.01
- type: contact_speed
  max_m_s: 0.3
- type: contact_fraction
  min: 0.9
- type: max_tilt
  bound_deg: 20
- type: deadline_misses
  max: 0
- type: min_force_in_contact
  bound_n: 0.2
  settle_s: 0.0
- type: max_pitch_in_contact
clock:
  startup_timeout_s: 180
