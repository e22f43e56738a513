"""feddpr_server: aggregation, mu_global schedules, rounds, run records and the server node.

Importing the package pins MKL's reproducible mode before torch computes anything (the
numeric contract, ``feddpr_core.numerics``).
"""
from feddpr_core.numerics import pin_blas_mode as _pin_blas_mode

_pin_blas_mode()
