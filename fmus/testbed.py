"""The document's air-bearing test bed (chapter 6): one definition of each model constant.

Every component that needs one of these imports it from here (the module is copied into each
FMU with ``attitude.py`` and ``errors.py``), so the plant, the estimator's presets, the laws and
the analysis cannot drift apart. SI units: kg m^2, N m, rad, rad/s, nT.
"""

from __future__ import annotations

import math

__all__ = ["INERTIA", "T_Q", "NU", "MU", "M_REF"]

#: ``(J_xx, J_yy, J_zz, J_xy, J_xz, J_yz)`` of the table, kg m^2
INERTIA = (2.21, 1.91, 2.17, 0.0, 0.0, 0.0)
#: Torque of one valve pair per axis at 2 bar (2.21-2.22), N m
T_Q = 0.0445
#: Euler-angle sensor sigmas ``(phi, theta, psi)`` per 20 Hz sample, rad
NU = (math.radians(0.046), math.radians(0.046), math.radians(0.013))
#: Gyro noise sigma per axis per 20 Hz sample, rad/s
MU = (math.radians(0.322),) * 3
#: Local geomagnetic field near the site, NED, nT (about 23 100 nT, inclination -38 deg,
#: declination -22 deg)
M_REF = (16880.0, -6820.0, -14220.0)
