# A voided (hanging) sleeper on ballasted track: the sleeper at x = 6 m (subgrade, point A) hangs from
# the rails over a void of 0–3 mm under both rail seats until the wheels push it onto the ballast (gap law,
# docs/model.md "The gap law"), against the intact track and the fully removed support, across speeds.
# Zhai's layered-track parameters are for 0.6 m sleepers, hence the spacing.
name: ballasted-voided-sleeper
description: Ballasted track, one voided sleeper at A with a gap of 0-3 mm, against intact and removed support
base:
  track:
    kind: ballasted
    sleeper_spacing: 0.6
  train:
    cars: 2
axes:
  train.speed: [40, 60, 80, 100]
  unsupported_sleepers:
    intact: []
    gap_0.5mm: [{x: 6.0, side: both, gap: 0.0005}]
    gap_1mm: [{x: 6.0, side: both, gap: 0.001}]
    gap_2mm: [{x: 6.0, side: both, gap: 0.002}]
    gap_3mm: [{x: 6.0, side: both, gap: 0.003}]
    removed: [{x: 6.0, side: both}]
