# dock_wall with an unmodified MAVSDK offboard application as the unit under test: the harness plays PX4
# (links.profile px4-offboard, hil.px4). The app arms, starts offboard, streams attitude setpoints, docks
# and holds contact with the force set by pitch. Real time: the app runs on its own clock.
name: dock_wall_offboard
description: Dock on a flat wall with the MAVSDK attitude-setpoint example as the offboard app.
seed: 1
duration_s: 24
world:
  wall: {x_m: 2.312}          # the front pad starts 1.5 m from the surface
start: {pos: [0.5, 0.0, 1.0]}
mission:
  dock: {approach_speed_m_s: 0.15, push_past_m: 0.05, settle_s: 1.0}
links: {profile: px4-offboard}
clock: {mode: realtime, deadline_s: 5.0, startup_timeout_s: 30}
controller: "python3 examples/mavsdk_offboard/attitude_dock.py --connect {mavlink_url} --config {config}"
checks:
  - {type: contact_established, before_s: 20}
  - {type: contact_speed, max_m_s: 0.3}
  - {type: docked_for, min_s: 5}
  - {type: no_rebound, max_gap_m: 0.01}
  - {type: max_pitch_in_contact}   # rule (12)
  - {type: max_tilt, bound_deg: 20}
  - {type: deadline_misses, max: 0}   # px4-offboard: setpoint gaps > 0.5 s (below 2 Hz) in offboard
