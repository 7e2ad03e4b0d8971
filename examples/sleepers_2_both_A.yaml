# Two unsupported sleepers at point A (x = 6.0 and 7.0 m), side: both.
unsupported_sleepers: [{x: 6.0, side: both}, {x: 7.0, side: both}]
