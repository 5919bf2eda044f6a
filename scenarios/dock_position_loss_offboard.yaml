# dock_position_loss with the MAVSDK attitude-setpoint example as the unit under test (links.profile
# px4-offboard): mocap is off from the moment the front pad is 0.4 m from the surface (plant truth) until
# a pad touches. The emulated PX4 estimator stops fusing, dead-reckons on the IMU, and says so (ODOMETRY
# quality 0, growing covariance; after 0.2 s ESTIMATOR_STATUS and SYS_STATUS drop vision position, so
# MAVSDK's health() reports local position not OK); the app flies on what PX4 gives it.
name: dock_position_loss_offboard
description: Offboard app docks with mocap off for the last 0.4 m, until contact.
seed: 1
duration_s: 22
world:
  wall: {x_m: 2.312}
start: {pos: [0.5, 0.0, 1.0]}
mission:
  dock: {approach_speed_m_s: 0.15, push_past_m: 0.05, settle_s: 1.0}
links: {profile: px4-offboard}
clock: {mode: realtime, deadline_s: 5.0, startup_timeout_s: 30}
controller: "python3 examples/mavsdk_offboard/attitude_dock.py --connect {mavlink_url} --config {config}"
faults:
  - name: mocap_blackout
    target: mocap
    type: off
    trigger: {kind: distance, below_m: 0.4}
    end: {kind: contact}
checks:
  - {type: fault_took_effect, fault: mocap_blackout}
  - {type: docked_within, fault: mocap_blackout, after: start, within_s: 6.0}
  - {type: no_rebound, max_gap_m: 0.01}
  - {type: contact_speed, max_m_s: 0.3}
  - {type: docked_for, min_s: 3}
  - {type: max_tilt, bound_deg: 20}
  - {type: deadline_misses, max: 0}   # px4-offboard: setpoint gaps > 0.5 s (below 2 Hz) in offboard
