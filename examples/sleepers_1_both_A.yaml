# One unsupported sleeper at point A (x = 6.0 m), side: both.
unsupported_sleepers: [{x: 6.0, side: both}]
