"""ijpf_drake: model-free in-hand manipulation with an inverse-Jacobian particle filter.

The pure-NumPy algorithms live in :mod:`ijpf_drake.core` (no Drake import);
the Drake systems, the Model O simulation and the hardware interfaces build on
them.
"""

__version__ = "0.1.0"
