name: identify_attitude
description: Hover, then chirp excitation of roll, pitch and yaw references in turn,
  for hil identify.
seed: 1
duration_s: 70
start:
  pos:
  - 0.5
  - 0.0
  - 1.0
mission:
  hover: {}
controller: baseline
rates:
  truth_hz: 250
excitation:
  axes:
  - roll
  - pitch
  - yaw
  f0_hz: 0.3
  f1_hz: 15
  bands_hz:
    yaw:
    - 0.1
    - 6
  amplitude_deg: 4
  per_axis_s: 20
  start_s: 3
  gap_s: 2
  taper_s: 0.5
checks:
- type: max_tilt
  bound_deg: 12
- type: position_rmse
  bound_m: 0.25
- type: deadline_misses
  max: 0
clock:
  startup_timeout_s: 180
