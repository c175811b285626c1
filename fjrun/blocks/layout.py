"""Index constants shared by the builder and the compiled loop (the fixed interface).

Every compiled function of the loop and of the integrators takes the same two
tables, whatever the plant, the controller or the features:

    it   int64[:]    header (IT_* below), then one row of BLOCK_ROW + extra ints
                     per block (B_* below); the header holds the index in ``it``
                     of each block's row ("base")
    fp   float64[:]  every float parameter: the signal terms, both plant parameter
                     sets (nominal: what the controller sees; actual: what is
                     simulated), each block's parameters (gains, RBF centres, ...)

The builder (:mod:`fjrun.build`) computes every offset; no compiled function
writes an offset by hand except within its own block's areas.

State x: the plant's states first ([q_link, dq_link, q_motor, dq_motor], n
each), then each block's states at its B_XO. Signals y: the COMMON_SIGNALS
(n each, fixed slots Y_* * n), then each block's signals at its B_YO.
A sampled-data loop (fjrun.blocks.sampled) adds its held values as states
hold.* of zero rate after the controller's (changed only by the per-sample
update, so every integrator records them).
Scratch w: w[W_REF : W_REF + n] = ddq_ref, w[it[IT_WMEAS] :][:4n] = the
measurement (q_link, dq_link, q_motor, dq_motor as the controller receives
them), then each block's own scratch at its B_WO (B_WN floats).
"""

# header of it
IT_N = 0  # joints
IT_NX = 1  # state length
IT_NY = 2  # signal length
IT_NW = 3  # scratch length
IT_SIG = 4  # offset in fp of the signal-term table (TERM_COLS floats a row)
IT_NSIG = 5  # signal-term rows
IT_WMEAS = 6  # offset in w of the measurement (4 n floats)
IT_PLANT = 7  # base (index in it) of the plant row
IT_SENSOR = 8  # base of the measurement block's row
IT_CTRL = 9  # base of the controller's row
IT_ACT = 10  # base of the actuator's row
IT_SAMPLED = 11  # sampled-data loop: 0 continuous, SAMPLED_EULER, SAMPLED_EXACT
IT_XHOLD = 12  # sampled: offset in x of the held values (HOLD_* below), states of zero rate
IT_SMOOTH = 13  # reference.smooth_start: offset in fp of [T, q0 (n)]; -1 off
# sampled-data loop: the addresses of its entry points (fjrun.blocks.abi HOOKS["sampled"]),
# compiled only for a sampled run; 0 for the continuous loop
IT_FN_SAMPLED_LOOP = 14  # the right-hand side between samples
IT_FN_SAMPLE_UPDATE = 15  # the per-sample update (its sample index as b)
IT_FN_PLANT_ONLY = 16  # the plant alone under the held torque (rk4's euler stages)
IT_HEADER = 17

SAMPLED_EULER = 1
SAMPLED_EXACT = 2

# held values of a sampled-data loop at x[it[IT_XHOLD] + HOLD_* n]: the measurement
# (q_link, dq_link, q_motor, dq_motor), the controller's own torque u, the applied
# torque tau, the command tau_cmd (n each), then the sample time t_k (one float)
HOLD_MEAS, HOLD_U, HOLD_TAU, HOLD_CMD = 0, 4, 5, 6
HOLD_ROWS = 7
HOLD_STATES = ("q_link_meas", "dq_link_meas", "q_motor_meas", "dq_motor_meas", "u", "tau",
               "tau_cmd")

# a block's row in it, at its base b: it[b + B_*]
B_KIND = 0  # kind code (its position in fjrun.blocks.registry; for labels only)
B_XO = 1  # offset of its states in x (and of their derivatives in dx)
B_XN = 2  # number of states
B_YO = 3  # offset of its signals in y
B_YN = 4  # number of signals
B_PO = 5  # offset of its parameters in fp
B_PN = 6  # number of parameters
B_WO = 7  # offset of its scratch in w
B_WN = 8  # scratch floats
B_FN = 9  # the addresses of its hooks (fjrun.blocks.abi.HOOKS), FN_SLOTS of them
FN_SLOTS = 5
B_EXTRA = 14  # first of the block's own ints (its module's INTS names them)
BLOCK_ROW = 14

# hook k of a stage's block: it[b + B_FN + k] (fjrun.blocks.abi.HOOKS order)
FN_MEASURE = 0  # sensor
FN_OUTPUT, FN_UPDATE = 0, 1  # controller
FN_APPLY = 0  # actuator
FN_MASS_MATRIX, FN_CORIOLIS, FN_GRAVITY, FN_MASS_AND_BIAS, FN_DERIV = 0, 1, 2, 3, 4  # plant

W_REF = 0  # ddq_ref in w[0:n]
# the measurement at w[it[IT_WMEAS] + M_* n] (n each), as the controller receives it
M_Q_LINK, M_DQ_LINK, M_Q_MOTOR, M_DQ_MOTOR = range(4)

# signal ids and term kinds of the signal-term table (rows: sid, joint, kind, a, b, c)
SIG_REF = 0
SIG_DIST_LINK = 1
SIG_DIST_MOTOR = 2
SIG_TORQUE = 3
TERM_CONSTANT = 0
TERM_SINE = 1
TERM_COLS = 6

# common signal blocks (each n long) at the start of y
Y_QREF = 0
Y_DQREF = 1
Y_TAU = 2
Y_TAUCMD = 3
Y_E = 4
Y_TDL = 5
Y_TDR = 6
Y_COMMON = 7
COMMON_SIGNALS = ("q_ref", "dq_ref", "tau", "tau_cmd", "e", "tau_dl", "tau_dr")

# the plant's state blocks (each n long) at the start of x
PLANT_STATES = ("q_link", "dq_link", "q_motor", "dq_motor")

# a plant parameter set at offset po in fp: the rows every plant kind has, n each,
# then the kind's own parameters from po + PLANT_COMMON * n
P_K = 0  # joint stiffness [N m/rad]
P_J = 1  # motor inertia [kg m^2]
P_B = 2  # motor viscous damping [N m s/rad]
P_FC = 3  # motor Coulomb friction [N m] (as fc tanh(dq_r / v_eps))
P_VEPS = 4  # velocity scale of the Coulomb friction's smooth sign [rad/s]
PLANT_COMMON = 5
