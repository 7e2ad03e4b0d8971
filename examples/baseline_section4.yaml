# The paper's Section 4 intact baseline: 5 ICE3-type trailer cars at 100 m/s, 32 m girder between 12 m subgrade sections.
{}
