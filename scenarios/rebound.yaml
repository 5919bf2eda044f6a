# A fast approach that bounces off the wall (the hybrid automaton's rebound edge {FF, FF}) and then docks.
name: rebound
description: Approach at 1.0 m/s, bounce, come back and dock.
seed: 6
duration_s: 10
world:
  wall: {x_m: 2.312}
start: {pos: [0.5, 0.0, 1.0]}
mission:
  dock: {approach_speed_m_s: 1.0, push_past_m: 0.05, settle_s: 0.5}
controller: hybrid-online
checks:
  - {type: rebounded, min_gap_m: 0.01}
  - {type: docked_for, min_s: 4}
  - {type: max_pitch_in_contact}
  - {type: deadline_misses, max: 0}
