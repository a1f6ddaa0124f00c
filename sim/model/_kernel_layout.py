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
S_SWITCHES = 6  # switches located (mode changes within steps)
S_CAPPED = 7  # steps that reached MAX_EVENTS switches (their rest ran unchecked)
NSTATS = 8

# diagnostics written by rhs
D_DEPTH = 0
D_CONTACT = 1
D_WOB = 2
D_TOB = 3
# switching functions of the current mode (all >= 0 while the mode holds; an event is one of
# them going negative): rotation (2), contact, axial (2)
D_G_ROT = 4
D_G_ROT2 = 5
D_G_CONTACT = 6
D_G_AX = 7
D_G_AX2 = 8
NG = 5
NDIAG = 9

# the switch state (mode) of the hybrid system, kept between calls
M_ROT = 0  # ROT_*
M_AX = 1  # AX_*
M_CON = 2  # 1 in contact (some blade below the rock surface), 0 off bottom
M_VALID = 3  # 0: not set yet (derived from the state on the next run)
NMODE = 4

ROT_BWD = -1  # phi' < 0
ROT_STUCK = 0  # phi' = 0, the torque on bit holds the string's torque (set-valued)
ROT_FWD = 1  # phi' > 0, cutting

AX_FREE = 0  # off bottom
AX_DOWN = 1  # in contact, x' > 0: wear-flat friction wf (cutting)
AX_UP = 2  # in contact, x' < 0: no wear-flat friction
AX_HOLD = 3  # cutting, x' = 0: wear-flat friction set-valued in [0, wf]
AX_PIN = 4  # not cutting, x' = 0: no penetration without rotation, the rock takes the load

# scratch: k1..k4, stage state, step-start state, end derivative, interpolated state, spare
# derivative, two diag blocks, the switching functions at a step's end
WORK = 9 * 6 + 2 * NDIAG + NG

# One float64 buffer holds everything of a simulator but the blade indices, so that a call
# from Python (the rig loop: one call per millisecond) passes few arguments:
#   [0:6] y | par | stats | mode | work | theta[n] | old_v[n] | old_s[n] | prof_v[N] | prof_s[N]
# and one int64 buffer: [n, N, kidx[0..n-1]].
O_Y = 0
O_PAR = 6
O_STATS = O_PAR + NPAR
O_MODE = O_STATS + NSTATS
O_WORK = O_MODE + NMODE
O_BLADES = O_WORK + WORK


def packed_size(n: int, points: int) -> int:
    return O_BLADES + 3 * n + 2 * points
