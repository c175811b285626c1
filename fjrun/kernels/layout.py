"""Index constants shared by the Python builder and the compiled kernels.

Kernel arguments, always in this order::

    ip   int64[:]      header (IP_* below)
    pn   float64[:, :] nominal plant rows (P_* below) x joints: what the controller sees
    pa   float64[:, :] actual plant rows x joints: what is simulated
    cp   float64[:, :] controller parameter rows x joints (rows per controller module)
    sig  float64[:, :] signal terms, one per row: (SIG_*, joint, kind, a, b, c)
    cl   float64[:, :] link RBF centres (nodes x inputs)
    cr   float64[:, :] motor RBF centres (nodes x inputs)

State vector x: [q_link(n), dq_link(n), q_motor(n), dq_motor(n), controller states].
Signal vector y: [q_ref, dq_ref, tau, tau_cmd, e, tau_dl, tau_dr] (n each), then
controller signals.
"""

# header ip
IP_N = 0  # joints
IP_PLANT = 1  # plant kind code
IP_CTRL = 2  # controller kind code
IP_NX = 3  # state length
IP_NY = 4  # signal length
IP_NL = 5  # link RBF nodes
IP_NR = 6  # motor RBF nodes
IP_READING = 7  # proposed: 0 surrogate, 1 true velocities
IP_RBF = 8  # proposed: networks enabled
IP_SAT = 9  # actuator saturation on
IP_SAMPLED = 10  # sampled-data loop: 0 off (continuous), SAMPLED_EULER, SAMPLED_EXACT
IP_WHOLD = 11  # sampled: offset in w of the held values (fjrun.kernels.sampled)
IP_SIZE = 12

SAMPLED_EULER = 1
SAMPLED_EXACT = 2

# plant kinds
PLANT_SINGLE_LINK = 0

# controller kinds
CTRL_OPEN_LOOP = 0
CTRL_DSC = 1
CTRL_PROPOSED = 2

# plant parameter rows
P_M = 0  # link mass [kg]
P_L = 1  # length to centre of mass [m]
P_G = 2  # gravity [m/s^2]
P_D = 3  # link inertia [kg m^2]
P_K = 4  # joint stiffness [N m/rad]
P_J = 5  # motor inertia [kg m^2]
P_TAUMAX = 6  # actuator limit [N m]
P_B = 7  # motor viscous damping [N m s/rad]
P_FC = 8  # motor Coulomb friction [N m]
P_VEPS = 9  # velocity scale of the Coulomb friction's smooth sign [rad/s]
P_ROWS = 10

# signal ids and term kinds
SIG_REF = 0
SIG_DIST_LINK = 1
SIG_DIST_MOTOR = 2
SIG_TORQUE = 3
SIG_SMOOTH = 4  # smooth start: one row per joint (SIG_SMOOTH, joint, 0, T, q0, 0)
TERM_CONSTANT = 0
TERM_SINE = 1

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
