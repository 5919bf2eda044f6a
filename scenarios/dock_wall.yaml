# Start 1.5 m from the wall, approach, touch it at <= 0.3 m/s, stay docked 5 s.
name: dock_wall
description: Dock on a flat wall from 1.5 m and hold contact.
seed: 1
duration_s: 16
world:
  wall: {x_m: 2.312}          # the front pad starts 1.5 m from the surface
start: {pos: [0.5, 0.0, 1.0]}
mission:
  dock: {approach_speed_m_s: 0.25, push_past_m: 0.05, settle_s: 1.0}
controller: hybrid-online
checks:
  - {type: contact_established, before_s: 9}
  - {type: contact_speed, max_m_s: 0.3}
  - {type: docked_for, min_s: 5}
  - {type: no_rebound, max_gap_m: 0.01}
  # rule (11), every sample in contact from the first touch on (settle 0): the controller's touch-down
  # (controllers/hybrid/controller.py, TOUCHDOWN_STEPS) presses with the force pitch for the last
  # ticks before the touch, so the pad touches pushing and stays on the wall (measured, seeds 1-12,
  # both hybrid laws: no lift-off, min force 0.37-0.42 N).
  - {type: min_force_in_contact, bound_n: 0.2, settle_s: 0.0}
  - {type: max_pitch_in_contact, bound_rad: 0.2617993877991494}   # rule (12), pi/12
  - {type: max_tilt, bound_deg: 20}
  - {type: deadline_misses, max: 0}
