# A single moving force on a simply supported beam (compare with Fryba's series, tests/analytic.py).
bridge: {start: 0.0, spans: [25.0], youngs_modulus: 2.87e9, inertia_vertical: 1.144, area: 1.0,
         mass_per_length: 2303.0, damping_ratio: 0.0, element_length: 0.5}
track: null
train: {speed: 75.0, cars: 1, vehicle: {kind: moving_force, length: 1.0, axle_positions: [0.0], axle_loads: [1.0e5]}}
solver: {time_step: 2.0e-4}
