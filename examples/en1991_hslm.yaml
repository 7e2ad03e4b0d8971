# EN 1991-2 dynamic check (6.4.6) of the default bridge (the paper's 32 m prestressed concrete box girder,
# f0 = 4.55 Hz): the ten HSLM-A universal trains of 6.4.6.1.1 (Table 6.3, Figure 6.12) over 140-420 km/h in 5 km/h
# steps (10 x 57 = 570 cases) as moving forces on the bridge, the EN practice (track: null).
# Run:   ttbi run examples/en1991_hslm.yaml                 (about 3 minutes on 2 cores; benchmarks/en1991_bench.py)
# Then:  ttbi en1991 STUDY_ID --envelope --plots en1991     (max deck acceleration per train, pass/fail, both
#        φ'_dyn, and the envelope and φ'_dyn figures; `ttbi run` also writes them under plots/en1991-hslm-32m/)
name: en1991-hslm-32m
description: >
  HSLM-A1..A10, 140-420 km/h in 5 km/h steps, on the default 32 m simply supported box girder (EI = 3.83e11 N·m²,
  m = 43.6 t/m), EN 1991-2 Table 6.6 damping for prestressed concrete (1.0 % for L ≥ 20 m), ballastless deck
  (direct fastening, the default bridge's track): limit 5 m/s² (EN 1990 A2.4.4.2.1).
base:
  track: null
  bridge:
    construction: prestressed_concrete
    damping_ratio: en1991
    deck_type: direct_fastening
  train:
    vehicle: {kind: hslm_a}
  output:
    keep_series: false
axes:
  train.vehicle.number: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
  train.speed: {from: 140, to: 420, step: 5, unit: km/h}
