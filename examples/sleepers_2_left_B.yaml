# Two unsupported sleepers at point B (x = 28.0 and 29.0 m), side: left.
unsupported_sleepers: [{x: 28.0, side: left}, {x: 29.0, side: left}]
