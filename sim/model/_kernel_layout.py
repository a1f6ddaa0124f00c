"""Array layouts shared by the compiled kernel (``_kernel``, ``_kernel_aot``) and its callers.

Kept free of numba so that a caller can use the ahead-of-time compiled kernel without
importing numba.
"""

from __future__ import annotations

# The one set of equations of motion (``_kernel.rhs``), in any consistent units: the paper's
# configuration is the dimensionless model of ``sim.model.params`` (unit mass and inertia),
# the rig's is SI (``sim.model.plant.PlantConfiguration`` fills these):
#   axial: M x'' = W - Ka (x - x_top) - Ca (x' - v_ref) - (rock force)
#   bit:   J phi'' = Kt (top - phi) + Cw (top' - phi') - Cb phi' + T_bit - (torque on bit)
#   top:   prescribed speed (top' = omega_top), or driven (an inertia Jt:
#          Jt top'' = T_top - Ct top' - Kt (top - phi) - Cw (top' - phi')), or rigid (top = bit)
P_KA = 0  # axial stiffness between the top and the bit (model beta^2)
P_PSI = 1  # cutting force per depth of cut (model psi; SI xi eps a)
P_CA = 2  # axial damping (model 2 zeta beta)
P_CB = 3  # damping of the bit speed (model 2 kappa)
P_WF = 4  # wear-flat friction force (capacity)
P_TF = 5  # wear-flat friction torque at that force
P_H = 6  # profile grid spacing (rad)
P_TOP_SPEED = 7  # input: top angular speed omega0 (prescribed top)
P_LOAD = 8  # input: static axial load w0 (weight less hook load; the rig: the dead weight)
P_TOP_V = 9  # input: top axial speed v0
P_INV_H = 10  # 1 / profile grid spacing
P_MASS = 11  # axial mass M (model 1)
P_INV_MASS = 12  # 1 / M
P_INV_INERTIA = 13  # 1 / J, the bit's rotary inertia (model 1)
P_KT = 14  # torsional stiffness between the top and the bit (model 1)
P_CW = 15  # damping of the twist rate top' - phi' (model 0)
P_CTQ = 16  # cutting torque per depth of cut (model 1; SI a^2 eps / 2)
P_T_BIT = 17  # input: external torque on the bit, forward (model 0)
P_TOP_MODE = 18  # TOP_*
P_INV_TOP_INERTIA = 19  # 1 / Jt (driven top)
P_TOP_DAMP = 20  # Ct, viscous loss of the driven top
P_T_TOP = 21  # input: drive torque on the top (driven top)
P_V_REF = 22  # input: axial speed the axial damping acts about (model 0)
P_CF = 23  # cutting-face friction torque per cutting force (0: no such term; SI gamma a / 2)
P_CF_DMU = 24  # its velocity-weakening part dmu
P_CF_WS = 25  # its speed w_s
P_CF_DELTA = 26  # its exponent delta
P_CF_CV = 27  # its viscous coefficient c_v
NPAR = 28

TOP_PRESCRIBED = 0  # the top turns at P_TOP_SPEED (the paper's model)
TOP_DRIVEN = 1  # the top is an inertia driven by P_T_TOP (the rig's motor, flexible shaft)
TOP_RIGID = 2  # the top is the bit (the rig's rigid shaft: one rotary DOF)

NY = 7  # state: x, x', phi, phi', top angle, top axial position, top speed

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
D_FCUT = 9  # cutting force (psi d while cutting)
D_FF = 10  # wear-flat friction force
NDIAG = 11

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
WORK = 9 * NY + 2 * NDIAG + NG
WORK_DIAG = 9 * NY  # where the current state's diag block starts in ``work``

# One float64 buffer holds everything of a simulator but the blade indices, so that a call
# from Python (the rig loop: one call per millisecond) passes few arguments:
#   [0:NY] y | par | stats | mode | work | theta[n] | old_v[n] | old_s[n] | prof_v[N] | prof_s[N]
# and one int64 buffer: [n, N, kidx[0..n-1]].
O_Y = 0
O_PAR = NY
O_STATS = O_PAR + NPAR
O_MODE = O_STATS + NSTATS
O_WORK = O_MODE + NMODE
O_BLADES = O_WORK + WORK


def packed_size(n: int, points: int) -> int:
    return O_BLADES + 3 * n + 2 * points
