# One unsupported sleeper at point B (x = 28.0 m), side: both.
unsupported_sleepers: [{x: 28.0, side: both}]
