# The paper's Example 1 (Yang & Yau): a sprung mass crossing a 25 m simply supported beam, no track, no damping.
bridge: {start: 0.0, spans: [25.0], youngs_modulus: 2.87e9, inertia_vertical: 2.9, area: 1.0,
         mass_per_length: 2303.0, damping_ratio: 0.0, element_length: 0.5}
track: null
train: {speed: 27.78, cars: 1, vehicle: {kind: sprung_mass, mass: 5757.0, stiffness: 1.595e6}}
solver: {time_step: 2.0e-4}
