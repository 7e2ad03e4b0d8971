# EN 1991-2 dynamic check (6.4.6, Annex E): the ten HSLM-A universal trains over 140-420 km/h in 10 km/h steps
# (290 cases) as moving forces on a 20 m simply supported prestressed concrete span, the EN practice (track: null).
# Run:   ttbi run examples/en1991_hslm.yaml --plots ''     (a few minutes on 2 cores)
# Then:  ttbi en1991 STUDY_ID --envelope                    (max deck acceleration per train, pass/fail, both φ'_dyn)
name: en1991-hslm-20m
description: >
  HSLM-A1..A10, 140-420 km/h, 20 m prestressed concrete span (m = 20 t/m, EI = 8.6e10 N·m², f0 = 8.2 Hz),
  EN 1991-2 Table 6.6 damping (1.0 % for L = 20 m), ballasted deck limit 3.5 m/s² (EN 1990 A2.4.4.2.1).
base:
  track: null
  bridge:
    start: 0.0
    spans: [20.0]
    mass_per_length: 20000.0
    inertia_vertical: 2.5
    area: 8.0
    construction: prestressed_concrete
    damping_ratio: en1991
    deck_type: ballasted
  train:
    vehicle: {kind: hslm_a}
  output:
    keep_series: false
axes:
  train.vehicle.number: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
  train.speed: {from: 140, to: 420, step: 10, unit: km/h}
