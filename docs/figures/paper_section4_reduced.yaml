# The study behind the README's figure (docs/figures/paper_section4_wheel_force_A.png): the paper's Section 4
# defects (examples/paper_section4.yaml) with 2 cars instead of 5 and 4 speeds instead of 5 (no 20 m/s), at the
# default (converged) time step: 2.2 million steps instead of 5.5 (`ttbi validate`: 7 CPU-minutes at 0.2 ms per step;
# the committed figure took 23 CPU-minutes on a 2-core machine loaded by other jobs). Regenerate:
#   ttbi run docs/figures/paper_section4_reduced.yaml --database /tmp/fig.db --plots /tmp/fig --workers 1
#   cp /tmp/fig/paper-section4-reduced/speed-wheel_rail_force_vertical_left_A.png docs/figures/paper_section4_wheel_force_A.png
name: paper-section4-reduced
description: Yang et al. (2022) Section 4 defects, reduced for the README figure (2 cars, 40-100 m/s)
base:
  train:
    cars: 2
axes:
  train.speed: [40, 60, 80, 100]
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
