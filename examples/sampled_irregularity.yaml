# Track irregularity as it is: 64 realisations of the German low-disturbance spectrum (the irregularity seed drawn
# as a sampled whole number) on the paper's bridge, at five speeds, intact and with one or two unsupported sleepers
# at B (x = 28 m, bridge mid-span, both rails). Every defect case has its twin intact baseline (the same track
# realisation), so each amplification is a ratio of twins.
#   ttbi stats ID --metric bridge_deck_acceleration_en_span1        percentiles, P(> the EN deck limit)
#   ttbi stats ID --metric wheel_rail_force_vertical_left --of amplification
#   ttbi plot ID percentiles · ttbi stats ID --convergence · ttbi extend ID --samples 128 (reuses these 960 cases)
name: irregularity-realisations
description: 64 German-low track realisations x 5 speeds x intact, 1 and 2 unsupported sleepers at B
base:
  irregularity: {kind: german_low}
  output: {keep_series: false}
axes:
  train.speed: [60, 70, 80, 90, 100]
  unsupported_sleepers:
    intact: []
    B1: [{x: 28.0}]
    B2: [{x: 28.0}, {x: 29.0}]
sampling:
  samples: 64
  design: sobol          # a scrambled Sobol' sequence: more samples later add rows, they do not redraw these
  seed: 1
  distributions:
    irregularity.seed: {distribution: uniform, low: 0, high: 2147483647}
