name: hover
description: Hover at 1 m for 10 s under the default controller.
seed: 1
duration_s: 10
start:
  pos:
  - 0.5
  - 0.0
  - 1.0
mission:
  hover: {}
controller: baseline
checks:
- type: final_position
  tol_m: 0.05
- type: position_rmse
  bound_m: 0.03
- type: max_tilt
  bound_deg: 5
- type: deadline_misses
  max: 0
clock:
  startup_timeout_s: 180
