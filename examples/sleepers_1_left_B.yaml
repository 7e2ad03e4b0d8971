# One unsupported sleeper at point B (x = 28.0 m), side: left.
unsupported_sleepers: [{x: 28.0, side: left}]
