"""Layer 0, below everything: constants and names, errors, the numba policy (``jit``), Z-X-Y rotations and the
literature targets. Imports nothing of the package."""
