# Avis-style targeting (DSN 2021): a nominal run of dock_position_loss without its fault finds the
# controller's FF->PI switch (mode_lon on /ctrl/internal), and the mocap blackout starts at that switch
# plus each offset, for three seeds.
#   hil campaign campaigns/blackout_transitions.yaml --keep all
name: blackout_transitions
scenario: ../scenarios/dock_position_loss.yaml
overrides:
  faults[0].end: {kind: duration, s: 1.0}
sampler: {kind: mode_transitions, fault: 0, offsets_s: [-1.5, -1.0, -0.5, -0.2, 0.0], switches: "FF->PI", signal: mode_lon}
parameters:
  seed: {values: [1, 2, 3]}
