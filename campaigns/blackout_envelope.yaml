# Where does docking with the mocap blackout of scenarios/dock_position_loss.yaml stop working?
# The blackout starts when the front pad is below_m from the wall (0.2-1.5 m: at 1.5 m the whole
# approach is flown on the estimator's forward simulation) and lasts until contact; the approach speed
# and the mocap noise (1-10x the scenario's 0.5 mm) vary, and so does the seed.
#   hil campaign campaigns/blackout_envelope.yaml --jobs 2 --out campaigns-out/blackout_envelope
#   hil campaign report campaigns-out/blackout_envelope
name: blackout_envelope
description: dock_position_loss over blackout start, approach speed, mocap noise and seed
scenario: ../scenarios/dock_position_loss.yaml
overrides:
  duration_s: 20            # at 0.1 m/s the pad reaches the wall after ~16.5 s
sampler: {kind: sobol, n: 512, seed: 15}
parameters:
  faults[0].trigger.below_m: {low: 0.2, high: 1.5, nominal: 0.2}
  mission.dock.approach_speed_m_s: {low: 0.1, high: 0.5, nominal: 0.25}
  noise.mocap_pos_m: {low: 1.0, high: 10.0, relative: true}
  seed: {low: 1, high: 100000, integer: true}
