"""Array layouts shared by the compiled kernel (``_kernel``, ``_kernel_aot``) and its callers.

Kept free of numba so that a caller can use the ahead-of-time compiled kernel without
importing numba.
"""

from __future__ import annotations

P_BETA = 0
P_PSI = 1
P_ZETA = 2
P_KAPPA = 3
P_WF = 4  # dimensionless wear-flat friction force
P_TF = 5  # dimensionless wear-flat friction torque
P_H = 6  # profile grid spacing (rad)
P_TOP_SPEED = 7  # input: top angular speed omega0
P_LOAD = 8  # input: static axial load w0 (weight less hook load)
P_TOP_V = 9  # input: top axial speed v0
P_INV_H = 10  # 1 / profile grid spacing
NPAR = 11

# stats indices returned by run_steps
S_STICK = 0
S_BOUNCE = 1
S_FIRST_MIN = 2
S_FIRST_MAX = 3
S_LAST_MIN = 4
S_LAST_MAX = 5
NSTATS = 6

# diagnostics written by rhs
D_DEPTH = 0
D_CONTACT = 1
D_WOB = 2
D_TOB = 3
NDIAG = 4

WORK = 6 * 6 + 2 * NDIAG  # scratch: k1..k4, stage state, step-start state, two diag blocks

# One float64 buffer holds everything of a simulator but the blade indices, so that a call
# from Python (the rig loop: one call per millisecond) passes few arguments:
#   [0:6] y | par | stats | work | theta[n] | old_v[n] | old_s[n] | prof_v[N] | prof_s[N]
# and one int64 buffer: [n, N, kidx[0..n-1]].
O_Y = 0
O_PAR = 6
O_STATS = O_PAR + NPAR
O_WORK = O_STATS + NSTATS
O_BLADES = O_WORK + WORK


def packed_size(n: int, points: int) -> int:
    return O_BLADES + 3 * n + 2 * points
