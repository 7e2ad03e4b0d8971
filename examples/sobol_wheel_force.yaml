# Which uncertain parameter drives the amplification of the wheel-rail force by two unsupported sleepers at B?
# Six fields known to about ±20 % (support stiffness and damping, Hertz contact stiffness, bridge damping, car-body
# mass, primary suspension stiffness), Sobol' indices from a Saltelli design of 32 base samples: 32 × (6 + 2) = 256
# rows, each with its intact twin, at 100 m/s.
#   ttbi sensitivity ID --metric wheel_rail_force_vertical_left --of amplification     S1 and ST with intervals
#   ttbi plot ID sobol --of amplification · ttbi stats ID --convergence --of amplification
name: sobol-wheel-force
description: Sobol' indices of the wheel-force amplification by two unsupported sleepers at B, six fields
base:
  train: {speed: 100.0}
  output: {keep_series: false}
axes:
  unsupported_sleepers:
    B2: [{x: 28.0}, {x: 29.0}]
sampling:
  samples: 32
  analysis: sobol
  seed: 1
  distributions:
    track.support.vertical_stiffness: {distribution: uniform, low: 4.8e+7, high: 7.2e+7}       # N/m
    track.support.vertical_damping: {distribution: uniform, low: 6.0e+4, high: 9.0e+4}         # N·s/m
    contact.vertical_stiffness: {distribution: uniform, low: 1.12e+8, high: 1.68e+8}           # N/m
    bridge.damping_ratio: {distribution: uniform, low: 0.01, high: 0.03}                       # -
    train.vehicle.car_body_mass: {distribution: normal, mean: 44000.0, std: 2200.0}            # kg
    train.vehicle.primary_vertical_stiffness: {distribution: uniform, low: 5.6e+5, high: 8.4e+5}  # N/m
