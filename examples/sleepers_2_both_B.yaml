# Two unsupported sleepers at point B (x = 28.0 and 29.0 m), side: both.
unsupported_sleepers: [{x: 28.0, side: both}, {x: 29.0, side: both}]
