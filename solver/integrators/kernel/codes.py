"""The kernel's counters and status codes, shared with the fast integrator that reads them."""

# Slots of the int64 counters array shared with the integrator.
ITERATIONS_MAX, LIMIT_HITS, GRAZING, LIFT_OFFS, STATUS, FAILED_STEP = range(6)
COUNTERS = 6
OK, NOT_POSITIVE_DEFINITE, NOT_FINITE = 0, 1, 2
