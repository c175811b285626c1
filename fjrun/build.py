"""spec -> flat arrays: the one place a validated Experiment becomes a kernel problem.

Derived quantities (RBF centres, per-joint gain rows, the state and signal
layouts) are computed here once, never in the right-hand side.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from fjrun.errors import SpecError
from fjrun.kernels import dsc as k_dsc
from fjrun.kernels import proposed as k_prop
from fjrun.kernels.layout import (
    COMMON_SIGNALS,
    CTRL_DSC,
    CTRL_OPEN_LOOP,
    CTRL_PROPOSED,
    IP_CTRL,
    IP_N,
    IP_NL,
    IP_NR,
    IP_NX,
    IP_NY,
    IP_PLANT,
    IP_RBF,
    IP_READING,
    IP_SAMPLED,
    IP_SAT,
    IP_SIZE,
    IP_WHOLD,
    P_B,
    P_D,
    P_FC,
    P_G,
    P_J,
    P_K,
    P_L,
    P_M,
    P_ROWS,
    P_TAUMAX,
    P_VEPS,
    PLANT_SINGLE_LINK,
    SAMPLED_EULER,
    SAMPLED_EXACT,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    SIG_SMOOTH,
    SIG_TORQUE,
    TERM_SINE,
)
from fjrun.spec import DSC, Experiment, OpenLoop, Proposed, Spans, per_joint

__all__ = ["Problem", "build"]

PLANT_CODES = {"single-link": PLANT_SINGLE_LINK}


@dataclass(frozen=True)
class Problem:
    """Everything the kernels need, plus names for every slot."""

    spec: Experiment
    ip: np.ndarray
    pn: np.ndarray
    pa: np.ndarray
    cp: np.ndarray
    sig: np.ndarray
    cl: np.ndarray
    cr: np.ndarray
    state_names: tuple[str, ...]
    signal_names: tuple[str, ...]
    x0: np.ndarray = field(repr=False)
    # sampled-data loop (fjrun.kernels.sampled): parameters and pre-drawn noise
    sp: np.ndarray | None = field(default=None, repr=False)
    noise: np.ndarray | None = field(default=None, repr=False)

    @property
    def sampled(self) -> bool:
        return self.sp is not None

    @property
    def args(self) -> tuple:
        return (self.ip, self.pn, self.pa, self.cp, self.sig, self.cl, self.cr)

    @property
    def n(self) -> int:
        return int(self.ip[IP_N])

    def state_index(self, name: str) -> int:
        return self.state_names.index(name)

    def signal_index(self, name: str) -> int:
        return self.signal_names.index(name)


def _joint_names(base: str, n: int) -> list[str]:
    return [f"{base}_{i + 1}" for i in range(n)]


def _plant_rows(plant, n: int, actual=None) -> np.ndarray:
    rows = np.zeros((P_ROWS, n))
    src = plant if actual is None else actual
    for row, name in ((P_M, "m"), (P_L, "l"), (P_K, "k"), (P_D, "D"), (P_J, "J")):
        value = getattr(src, name)
        if value is None:  # actual plant field not set: nominal
            value = getattr(plant, name)
        where = f"plant.{'actual.' if actual is not None else ''}{name}"
        rows[row] = per_joint(value, n, where)
    g = plant.g if actual is None or actual.g is None else actual.g
    rows[P_G] = g
    for row, name in ((P_B, "B"), (P_FC, "fc")):
        value = getattr(src, name)
        if value is None:
            value = getattr(plant, name)
        where = f"plant.{'actual.' if actual is not None else ''}{name}"
        rows[row] = per_joint(value, n, where)
    rows[P_VEPS] = plant.v_eps
    rows[P_TAUMAX] = plant.tau_max if plant.tau_max is not None else np.inf
    return rows


def _signal_rows(spec: Experiment) -> np.ndarray:
    rows = []
    groups = [
        (SIG_REF, spec.reference.terms),
        (SIG_DIST_LINK, spec.disturbance.link),
        (SIG_DIST_MOTOR, spec.disturbance.motor),
    ]
    if isinstance(spec.controller, OpenLoop):
        groups.append((SIG_TORQUE, spec.controller.torque))
    for sid, terms in groups:
        for term in terms:
            joint = -1 if term.joint is None else term.joint - 1
            if term.kind == "sine":
                rows.append([sid, joint, TERM_SINE, term.amplitude, term.omega, term.phase])
            else:
                rows.append([sid, joint, 0, term.value, 0.0, 0.0])
    T = spec.reference.smooth_start
    if T > 0:
        n = spec.plant.n_joints
        q0 = per_joint(spec.plant.initial.q_link, n, "plant.initial.q_link")
        rows += [[SIG_SMOOTH, i, 0, T, q0[i], 0.0] for i in range(n)]
    return np.array(rows, dtype=np.float64).reshape(-1, 6)


def rbf_centres(nodes: int, span: list[float], layout: str) -> np.ndarray:
    """Centres c_j: ``diagonal`` (nodes x inputs) or ``grid`` (nodes**inputs x inputs)."""
    axis = np.linspace(-1.0, 1.0, nodes) if nodes > 1 else np.zeros(1)
    span_arr = np.asarray(span, dtype=np.float64)
    if layout == "diagonal":
        return np.ascontiguousarray(axis[:, None] * span_arr[None, :])
    grid = np.array(list(itertools.product(axis, repeat=len(span))), dtype=np.float64)
    if grid.shape[0] > 20000:
        raise SpecError(f"controller.rbf: grid layout gives {grid.shape[0]} centres (max 20000)")
    return np.ascontiguousarray(grid * span_arr[None, :])


def _net(rbf, which: str, n_inputs: int):
    over = getattr(rbf, which)
    nodes = over.nodes if over.nodes is not None else rbf.nodes
    span = over.span if over.span is not None else rbf.span
    width = over.width if over.width is not None else rbf.width
    layout = over.layout if over.layout is not None else rbf.layout
    w0 = over.w0 if over.w0 is not None else rbf.w0
    if isinstance(span, Spans):
        kinds = ("q_link", "dq_link", "q_motor") if which == "link" else (
            "q_link", "q_motor", "dq_motor", "tau")
        span_list = [getattr(span, k) for k in kinds for _ in range(n_inputs // len(kinds))]
    else:
        span_list = per_joint(span, n_inputs, f"controller.rbf.span ({which} network)")
    return rbf_centres(nodes, span_list, layout), width, w0


def build(spec: Experiment) -> Problem:
    """Turn a validated spec into kernel arrays, names and the initial state."""
    plant = spec.plant
    n = plant.n_joints
    pn = _plant_rows(plant, n)
    pa = _plant_rows(plant, n, plant.actual) if plant.actual is not None else pn.copy()
    ip = np.zeros(IP_SIZE, dtype=np.int64)
    ip[IP_N] = n
    ip[IP_PLANT] = PLANT_CODES[plant.kind]
    ip[IP_SAT] = int(plant.tau_max is not None)
    ini = plant.initial
    x0_plant = np.concatenate(
        [per_joint(getattr(ini, f), n, f"plant.initial.{f}")
         for f in ("q_link", "dq_link", "q_motor", "dq_motor")]
    )
    state_names = []
    for base in ("plant.q_link", "plant.dq_link", "plant.q_motor", "plant.dq_motor"):
        state_names += _joint_names(base, n)
    signal_names = []
    for base in COMMON_SIGNALS:
        signal_names += _joint_names(base, n)
    cl = np.zeros((1, 1))
    cr = np.zeros((1, 1))
    ctrl = spec.controller

    if isinstance(ctrl, DSC):
        ip[IP_CTRL] = CTRL_DSC
        cp = np.zeros((k_dsc.ROWS, n))
        for row, name in enumerate(("alpha2", "alpha3", "alpha4", "eta1", "eta2", "eta3", "eta4")):
            cp[row] = getattr(ctrl, name)
        for s in k_dsc.STATES:
            state_names += _joint_names(f"dsc.{s}", n)
        for s in k_dsc.SIGNALS:
            signal_names += _joint_names(f"dsc.{s}", n)
        xc0 = np.zeros(len(k_dsc.STATES) * n)
    elif isinstance(ctrl, Proposed):
        ip[IP_CTRL] = CTRL_PROPOSED
        ip[IP_READING] = int(ctrl.adaptation_error == "true")
        ip[IP_RBF] = int(ctrl.rbf.enabled)
        cp = np.zeros((k_prop.ROWS, n))
        for row, name in (
            (k_prop.H1, "h1"), (k_prop.KAPPA_L, "kappa_l"), (k_prop.H3, "h3"),
            (k_prop.KAPPA_R, "kappa_r"), (k_prop.ALPHA3, "alpha3"), (k_prop.ALPHA4, "alpha4"),
            (k_prop.ETA3, "eta3"), (k_prop.ETA4, "eta4"), (k_prop.F_L, "F_l"),
            (k_prop.ETA_L, "eta_l"), (k_prop.F_R, "F_r"), (k_prop.ETA_R, "eta_r"),
            (k_prop.TAU_FILTER, "tau_filter"),
        ):
            cp[row] = getattr(ctrl, name)
        cp[k_prop.KP] = per_joint(ctrl.kp, n, "controller.kp")
        cp[k_prop.KD] = per_joint(ctrl.kd, n, "controller.kd")
        cl, bl, w0l = _net(ctrl.rbf, "link", 3 * n)
        cr, br, w0r = _net(ctrl.rbf, "motor", 4 * n)
        cp[k_prop.WIDTH_L] = bl
        cp[k_prop.WIDTH_R] = br
        nl, nr = cl.shape[0], cr.shape[0]
        ip[IP_NL] = nl
        ip[IP_NR] = nr
        for s in k_prop.STATES:
            state_names += _joint_names(f"proposed.{s}", n)
        state_names += [f"proposed.W_link[{j}]_{i + 1}" for j in range(nl) for i in range(n)]
        state_names += [f"proposed.W_motor[{j}]_{i + 1}" for j in range(nr) for i in range(n)]
        for s in k_prop.SIGNALS:
            signal_names += _joint_names(f"proposed.{s}", n)
        signal_names += [f"proposed.{s}" for s in k_prop.SCALAR_SIGNALS]
        # observers start at the measured positions and the given velocity estimates
        z0 = np.concatenate([
            x0_plant[0:n], per_joint(ctrl.dq_link_hat0, n, "controller.dq_link_hat0"),
            x0_plant[2 * n : 3 * n], per_joint(ctrl.dq_motor_hat0, n, "controller.dq_motor_hat0"),
        ])
        w0 = ctrl.rbf.enabled
        xc0 = np.concatenate(
            [z0, np.zeros(3 * n), np.full(nl * n, w0l if w0 else 0.0),
             np.full(nr * n, w0r if w0 else 0.0)]
        )
    else:
        ip[IP_CTRL] = CTRL_OPEN_LOOP
        cp = np.zeros((1, n))
        xc0 = np.zeros(0)

    x0 = np.concatenate([x0_plant, xc0]).astype(np.float64)
    ip[IP_NX] = x0.shape[0]
    ip[IP_NY] = len(signal_names)
    sp, noise = _sampled(spec, ip, n)
    problem = Problem(
        spec=spec, ip=ip, pn=pn, pa=pa, cp=np.ascontiguousarray(cp), sig=_signal_rows(spec),
        cl=cl, cr=cr, state_names=tuple(state_names), signal_names=tuple(signal_names), x0=x0,
        sp=sp, noise=noise,
    )
    _init_filters(problem)
    return problem


def _sampled(spec: Experiment, ip: np.ndarray, n: int):
    """Header, parameters and noise of the sampled-data loop (None, None: continuous).

    Noise: numpy.random.default_rng(seed).standard_normal((samples, 2, n)), [k, 0]
    scaled by link_noise, [k, 1] by motor_noise (drawn only when a noise is on)."""
    from fjrun.kernels import sampled as k_smp
    from fjrun.kernels.closed_loop import workspace_size

    imp = spec.implementation
    if imp is None or not imp.sampled:
        return None, None
    ip[IP_WHOLD] = workspace_size(ip)  # the continuous scratch, then the held values
    ip[IP_SAMPLED] = SAMPLED_EULER if imp.discretization == "euler" else SAMPLED_EXACT
    rate = float(imp.rate_hz)
    sp = np.zeros(k_smp.SP_SIZE)
    sp[k_smp.SP_H] = 1.0 / rate
    sp[k_smp.SP_RATE] = rate
    sp[k_smp.SP_DL] = 2.0 * np.pi / imp.link_counts if imp.link_counts else 0.0
    sp[k_smp.SP_DM] = 2.0 * np.pi / imp.motor_counts if imp.motor_counts else 0.0
    sp[k_smp.SP_SLEW] = imp.torque_rate_max if imp.torque_rate_max is not None else np.inf
    sp[k_smp.SP_TAU0] = imp.initial_torque
    sp[k_smp.SP_VEL] = k_smp.VEL_SAMPLED if imp.velocity == "sampled" else k_smp.VEL_DIFFERENCE
    sp[k_smp.SP_DELAY] = imp.delay_samples
    samples = sample_count(spec.sim.t_end, rate)
    if imp.link_noise > 0 or imp.motor_noise > 0:
        sp[k_smp.SP_NOISE] = 1.0
        z = np.random.default_rng(imp.seed).standard_normal((samples, 2, n))
        z[:, 0, :] *= imp.link_noise
        z[:, 1, :] *= imp.motor_noise
        noise = np.ascontiguousarray(z)
    else:
        noise = np.zeros((0, 2, n))
    return sp, noise


def sample_count(t_end: float, rate: float) -> int:
    """Sample instants k / rate in [0, t_end) (as the compiled driver counts them)."""
    tol = 1e-10 * max(1.0, t_end)
    k = max(0, int(np.floor(t_end * rate)) - 2)
    while k / rate < t_end - tol:
        k += 1
    return k


def _init_filters(problem: Problem) -> None:
    """Every DSC filter starts at its input: x_if(0) = x_id(0), set in chain order.

    Each filter input depends only on the filters before it, so evaluating the
    signals after setting each filter gives exactly the sequential definition.
    """
    from fjrun.kernels.closed_loop import closed_loop, workspace_size

    spec = problem.spec
    n = problem.n
    x = problem.x0
    dx = np.empty_like(x)
    y = np.empty(len(problem.signal_names))
    # the continuous loop at t = 0 (a sampled loop's held values do not exist yet)
    ip = problem.ip.copy()
    ip[IP_SAMPLED] = 0
    args = (ip, *problem.args[1:])
    w = np.empty(workspace_size(ip))
    t0 = 0.0
    if isinstance(spec.controller, DSC):
        chain = [("dsc.x2f", "dsc.x2d"), ("dsc.x3f", "dsc.x3d"), ("dsc.x4f", "dsc.x4d")]
    elif isinstance(spec.controller, Proposed):
        chain = [("proposed.x3f", "proposed.x3d"), ("proposed.x4f", "proposed.x4d")]
    else:
        chain = []
    if getattr(spec.controller, "filter_init", "input") == "zero":
        chain = []
    for state, signal in chain:
        for i in range(1, n + 1):
            closed_loop(t0, x, dx, y, w, *args)
            x[problem.state_index(f"{state}_{i}")] = y[problem.signal_index(f"{signal}_{i}")]
    if isinstance(spec.controller, Proposed):
        # the torque filter starts at the initial torque (fixed point of the loop)
        for _ in range(50):
            closed_loop(t0, x, dx, y, w, *args)
            for i in range(1, n + 1):
                x[problem.state_index(f"proposed.tau_f_{i}")] = y[problem.signal_index(f"tau_{i}")]
