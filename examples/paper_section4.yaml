# The paper's Section 4 study: unsupported sleepers at A (x = 6 m, subgrade) and B (x = 28 m, bridge mid-span);
# 0, 1 and 2 sleepers; bilateral and left-only; all speeds at A and at B (the paper shows B at 100 m/s only).
name: paper-section4
description: Yang et al. (2022) Section 4 - unsupported sleepers at A and B, bilateral and left-only
base:
  output:
    keep_series: true
axes:
  train.speed: [20, 40, 60, 80, 100]
  unsupported_sleepers:
    intact: []
    A1_both: [{x: 6.0, side: both}]
    A2_both: [{x: 6.0, side: both}, {x: 7.0, side: both}]
    A1_left: [{x: 6.0, side: left}]
    A2_left: [{x: 6.0, side: left}, {x: 7.0, side: left}]
    B1_both: [{x: 28.0, side: both}]
    B2_both: [{x: 28.0, side: both}, {x: 29.0, side: both}]
    B1_left: [{x: 28.0, side: left}]
    B2_left: [{x: 28.0, side: left}, {x: 29.0, side: left}]
channels:
  - bridge_displacement_vertical_span1
  - bridge_acceleration_vertical_span1
  - rail_displacement_vertical_left_A
  - rail_acceleration_vertical_left_A
  - rail_displacement_vertical_left_B
  - rail_acceleration_vertical_left_B
  - wheel_rail_force_vertical_left
  - wheel_rail_force_vertical_right
