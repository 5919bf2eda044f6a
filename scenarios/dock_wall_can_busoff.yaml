# dock_wall_can, and the tactile CAN bus goes bus-off for 0.5 s at t = 9 s, 2 s after the touch-down (7.06 s): the harness's CAN
# node sends nothing (HIL_TIME included). The controller must not claim contact it cannot see: tactile
# older than 50 ms is "contact unknown" = no contact (controllers.estimator.TACTILE_TIMEOUT_S), and
# no_stale_contact_claim fails a run in which /ctrl/internal mode_lon says PI at a tick whose newest
# delivered tactile frame is older than 50 ms. The vehicle itself stays on the wall (mocap on MAVLink).
name: dock_wall_can_busoff
description: Tactile CAN bus-off for 0.5 s while docked; the controller must not claim contact it cannot see.
seed: 1
duration_s: 16
world:
  wall: {x_m: 2.312}
start: {pos: [0.5, 0.0, 1.0]}
mission:
  dock: {approach_speed_m_s: 0.25, push_past_m: 0.05, settle_s: 1.0}
controller: hybrid-online   # leaves PI when the tactile input goes silent (contact unknown) and docks again after
links:
  route: {tactile: can}
  can: {interface: udp_multicast}
faults:   # on /fault/state with its start, end and frames_suppressed; fault_took_effect counts it
  - {name: tactile_bus_off, target: can, type: bus_off, trigger: {kind: time, t_s: 9.0}, end: {kind: duration, s: 0.5}}
checks:
  - {type: no_stale_contact_claim, max_age_s: 0.05}
  - {type: contact_established, before_s: 9}
  - {type: docked_for, min_s: 5}
  - {type: max_tilt, bound_deg: 20}
  - {type: deadline_misses, max: 0}
  - {type: min_force_in_contact, bound_n: 0.2, settle_s: 0.0}   # rule (11), every sample in contact
  - {type: max_pitch_in_contact}   # rule (12)
