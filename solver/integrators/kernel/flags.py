"""Compile flags and unsigned index constants shared by the kernel's functions."""

import numpy as np

# Reassociation lets LLVM vectorize the dot products (band passes, Cholesky, contraction); the flags that assume
# no NaN or infinity stay off, so that the kernel's non-finite check still works.
FAST_MATH = {"reassoc", "contract", "nsz", "arcp"}


# Index arithmetic in the row loops is unsigned (uint64 constants below; numba would type int64 + uint64 as a float):
# signed indices into flat arrays get a wraparound check each, and slicing a row or a stretch of the vector per row
# compiled to clamping code and a dispatch on the dot product's length: about 75 instructions a row, which bound
# the passes more than the chain between rows did (in-loop unsigned indexing measured 1.2-1.4× faster alone).
_U1, _U2, _U3, _U4 = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
