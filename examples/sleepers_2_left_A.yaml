# Two unsupported sleepers at point A (x = 6.0 and 7.0 m), side: left.
unsupported_sleepers: [{x: 6.0, side: left}, {x: 7.0, side: left}]
