# Dock as in dock_wall, then follow a contact-force reference stepping 0.3 -> 0.8 -> 0.5 N
# (output-feedback force tracking, paper Sec. III-C). The force goes to the controller in
# SET_POSITION_TARGET_LOCAL_NED afx with FORCE_SET; the measured force is the front pad's touch sensor.
name: press_wall
description: Dock on a flat wall, then track a stepped contact force 0.3 -> 0.8 -> 0.5 N.
seed: 1
duration_s: 20
world:
  wall: {x_m: 2.312}          # the front pad starts 1.5 m from the surface
start: {pos: [0.5, 0.0, 1.0]}
mission:
  dock:
    approach_speed_m_s: 0.25
    push_past_m: 0.05
    settle_s: 1.0
    # dock pressing the default 0.5 N (first touch ~7.3 s), then the force program 0.3 -> 0.8 -> 0.5 N
    force_schedule: [[0.0, 0.5], [9.0, 0.3], [12.0, 0.8], [16.0, 0.5]]
controller: hybrid-online
checks:
  - {type: contact_established, before_s: 9}
  - {type: contact_speed, max_m_s: 0.3}
  - {type: no_rebound, max_gap_m: 0.01}
  - {type: docked_for, min_s: 9}
  # No loss of contact while tracking the force (docking settles by ~8.5 s; its bounce is no_rebound's).
  - {type: contact_fraction, min: 1.0, from_s: 9.0}
  - {type: force_rmse, bound_n: 0.1, settle_s: 1.0}
  - {type: min_force_in_contact, bound_n: 0.2, settle_s: 0.0}
  - {type: max_pitch_in_contact, bound_rad: 0.2617993877991494}
  - {type: deadline_misses, max: 0}
