"""The paper's scheme (Jia 2023, eqs. (13)-(33)), n joints: RBF-network observers
for the link and motor velocities, a "virtually applied" rigid-link torque and
dynamic surface control on the motor side.

States [z1, z2, z3, z4, x3f, x4f, tau_f (n each), W_l (N_l x n), W_r (N_r x n)];
signals [q_link_hat, dq_link_hat, q_motor_hat, dq_motor_hat, tau_l, x3d, x4d,
S3, S4, E_link_hat, E_motor_hat, tau_f] (n each), then |W_l|_F, |W_r|_F.

Only the measured positions x1, x3 are used, except with
``adaptation_error = "true"``, where the adaptive laws (25), (33) and the x~4
term of (32) take the true velocities x2, x4 as the paper writes them. In the
default ``surrogate`` reading the sensor hands the controller NaN for x2, x4:
any use would poison the run.

Parameters at fp[po:]: ROWS rows of n, then the link centres (N_l x 3n) and the
motor centres (N_r x 4n), row-major.
"""

from __future__ import annotations

import itertools
import math
from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.layout import (
    B_EXTRA,
    B_PO,
    B_WO,
    B_XO,
    B_YO,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    P_J,
    P_K,
    W_REF,
    Y_DQREF,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
)
from fjrun.blocks.linalg import matvec, solve_small
from fjrun.blocks.plants.dispatch import EX_KIND_WORK, mass_and_bias, plant_model
from fjrun.blocks.types import (
    FilterInit,
    Finite,
    FiniteOrList,
    Model,
    NonNegative,
    Packed,
    Positive,
    PositiveOrList,
    joint_names,
    per_joint,
)
from fjrun.errors import SpecError

KIND = "proposed"
LABEL = "proposed (observer + NN + DSC)"
SHORT_LABEL = "proposed"
STYLE = {"color": "#1f77b4", "ls": "-", "label": LABEL}
STATES = ("z1", "z2", "z3", "z4", "x3f", "x4f", "tau_f")  # then W_link, W_motor
SIGNALS = ("q_link_hat", "dq_link_hat", "q_motor_hat", "dq_motor_hat", "tau_l", "x3d",
           "x4d", "S3", "S4", "E_link_hat", "E_motor_hat", "tau_f")
SCALAR_SIGNALS = ("W_link_norm", "W_motor_norm")
FILTER_CHAIN = (("x3f", "x3d"), ("x4f", "x4d"))
MAX_RBF_CENTRES = 20000

# parameter rows (n each)
(H1, KAPPA_L, H3, KAPPA_R, ALPHA3, ALPHA4, ETA3, ETA4, F_L, ETA_L, F_R, ETA_R, KP, KD,
 TAU_FILTER, WIDTH_L, WIDTH_R) = range(17)
ROWS = 17
# extra ints of the controller row
EX_NL, EX_NR, EX_READING, EX_RBF, EX_CL, EX_CR = range(6)
INTS = ("nl", "nr", "reading", "rbf", "cl", "cr")

# optional hooks read by the generic modules (fjrun.blocks.registry)
FIGURE_ORDER = 0  # first in figures and legends
TUNED_GAINS = ("h1", "kappa_l", "h3", "kappa_r", "eta3", "eta4", "kp", "kd")  # compare --tune
# per-scenario figures of this controller's own signals: (signal, file name, title, y label)
FIGURES = (
    ("dq_link_err", "link_velocity_observer_error", "Link-velocity observer error",
     r"$\dot q_l - \hat{\dot q}_l$ [rad/s]"),
    ("dq_motor_err", "motor_velocity_observer_error", "Motor-velocity observer error",
     r"$\dot q_r - \hat{\dot q}_r$ [rad/s]"),
)


# ------------------------------------------------------------------- spec


class Spans(Model):
    """Half-widths of the centre range per kind of network input."""

    q_link: Positive = Field(1.5, description="link position x1 [rad]")
    dq_link: Positive = Field(3.0, description="link velocity estimate x^2 [rad/s]")
    q_motor: Positive = Field(10.0, description="motor position x3 [rad]")
    dq_motor: Positive = Field(200.0, description="motor velocity estimate x^4 [rad/s]")
    tau: Positive = Field(500.0, description="filtered torque tau_f [N m]")


SpanSpec = Positive | list[Positive] | Spans


class RBFNet(Model):
    """Per-network overrides of the shared RBF settings (unset = shared value)."""

    nodes: int | None = Field(None, ge=1, description="centres per input axis")
    span: SpanSpec | None = Field(None, description="centres cover [-span, span]")
    width: Positive | None = Field(None, description="Gaussian width b")
    layout: Literal["diagonal", "grid"] | None = None
    w0: Finite | None = Field(None, description="initial weight, every entry")


class RBF(Model):
    """RBF networks E^ = W^T psi(x), psi_j = exp(-|x - c_j|^2 / (2 b^2)).

    The paper gives none of these. ``layout = "diagonal"`` places ``nodes``
    centres c_j whose every component is the j-th point of linspace(-span, span)
    (scaled per input when ``span`` is a list), as in J. Liu's RBF examples;
    ``"grid"`` takes the full tensor product (nodes ** inputs centres).
    Link network input x^l = (x1, x^2, x3); motor network input
    x^r = (x1, x3, x^4, tau_f).
    """

    enabled: bool = Field(True, description="false switches both networks off (ablation)")
    nodes: int = Field(5, ge=1, description="centres per input axis")
    span: SpanSpec = Field(
        default_factory=Spans,
        description="centres cover [-span, span] on each input: a number for every input, "
        "a list (one per input of a network) or a table per kind of input; the default "
        "table covers the ranges seen in the paper's robust run",
    )
    width: Positive = Field(10.0, description="Gaussian width b")
    layout: Literal["diagonal", "grid"] = Field("diagonal", description="centre layout")
    w0: Finite = Field(0.0, description="initial weight, every entry")
    link: RBFNet = Field(default_factory=RBFNet, description="overrides for the link network")
    motor: RBFNet = Field(default_factory=RBFNet, description="overrides for the motor network")


class Spec(Model):
    """The paper's velocity-free RBF-observer + virtual-torque + DSC scheme (13)-(33)."""

    kind: Literal["proposed"]
    h1: Positive = Field(200.0, description="link observer gain H1 = h1 I [1/s]")
    kappa_l: Positive = Field(10.0, description="link observer gain kappa_l [1/s]")
    h3: Positive = Field(200.0, description="motor observer gain H3 = h3 I [1/s]")
    kappa_r: Positive = Field(50.0, description="motor observer gain kappa_r [1/s]")
    alpha3: Positive = Field(0.001, description="DSC filter time constant for x3d [s]")
    alpha4: Positive = Field(0.001, description="DSC filter time constant for x4d [s]")
    eta3: Positive = Field(100.0, description="surface gain S3 [1/s]")
    eta4: Positive = Field(200.0, description="surface gain S4 [1/s]")
    F_l: NonNegative = Field(1200.0, description="link adaptation gain F_l")
    adaptation_gains: Literal["paper", "normalised"] = Field(
        "paper", description="'paper': F_l as given, on every joint; 'normalised': a per-joint "
        "F_l that puts the surrogate adaptation loop's exact (coupled) stability margin at "
        "target_margin on the nominal model at the initial state, with the bound "
        "|psi|^2 <= nodes "
        "(fjrun.stability, docs/reproduction.md); F_l is then not used"
    )
    target_margin: Positive = Field(
        4.0, description="margin (> 1: stable) the 'normalised' adaptation gains aim at"
    )
    eta_l: NonNegative = Field(1e-4, description="link sigma-modification eta_l")
    F_r: NonNegative = Field(1e-5, description="motor adaptation gain F_r")
    eta_r: NonNegative = Field(1e-4, description="motor sigma-modification eta_r")
    kp: PositiveOrList = Field(
        100.0, description="rigid-link position gain KP [1/s^2]; not given in the paper"
    )
    kd: PositiveOrList = Field(
        20.0, description="rigid-link velocity gain KD [1/s]; not given in the paper"
    )
    filter_init: FilterInit = Field(
        "input", description="'input': DSC filters start at their input, x_if(0) = x_id(0); "
        "'zero': they start at 0 (the paper does not say)"
    )
    dq_link_hat0: FiniteOrList = Field(
        0.0, description="initial link velocity estimate z2(0) [rad/s]; the position "
        "estimates z1(0), z3(0) start at the measured positions (the paper does not say)"
    )
    dq_motor_hat0: FiniteOrList = Field(
        0.0, description="initial motor velocity estimate z4(0) [rad/s] (the paper does not say)"
    )
    tau_filter: Positive = Field(
        0.001,
        description="time constant of the low-pass filter tau -> tau_f feeding the motor "
        "network [s]; not given in the paper",
    )
    adaptation_error: Literal["surrogate", "true"] = Field(
        "surrogate",
        description="'surrogate': measurable stand-ins H1 x~1, H3 x~3 for x~2, x~4 "
        "(velocity-free); 'true': the paper's formulas with the simulator's true "
        "velocities (not implementable on hardware)",
    )
    rbf: RBF = Field(default_factory=RBF)


def reading(ctrl: dict) -> str:
    # every table and figure shows this label: the paper's literal reading needs the
    # unmeasured velocities
    r = ctrl.get("adaptation_error", "surrogate")
    return "true (not implementable on hardware)" if r == "true" else r


def measures_velocity(ctrl: Spec) -> bool:
    return ctrl.adaptation_error == "true"


def check(ctrl: Spec, n: int) -> None:
    """ValueError naming the field: per-joint lists and RBF networks of a sane size."""
    from fjrun.blocks.types import check_lengths

    check_lengths([("controller.kp", ctrl.kp), ("controller.kd", ctrl.kd),
                   ("controller.dq_link_hat0", ctrl.dq_link_hat0),
                   ("controller.dq_motor_hat0", ctrl.dq_motor_hat0)], n)
    rbf = ctrl.rbf
    for which, inputs in (("link", 3 * n), ("motor", 4 * n)):
        over = getattr(rbf, which)
        span = over.span if over.span is not None else rbf.span
        if isinstance(span, list) and len(span) != inputs:
            where = (f"controller.rbf.{which}.span" if over.span is not None
                     else "controller.rbf.span")
            hint = "" if over.span is not None else (
                ", so give per-network lists in controller.rbf.link.span and "
                "controller.rbf.motor.span")
            raise ValueError(
                f"{where}: expected {inputs} values (one per input of the {which} network), "
                f"got {len(span)}{hint}"
            )
        nodes = over.nodes if over.nodes is not None else rbf.nodes
        layout = over.layout if over.layout is not None else rbf.layout
        centres = nodes if layout == "diagonal" else nodes**inputs
        if centres > MAX_RBF_CENTRES:
            where = (f"controller.rbf.{which}.nodes" if over.nodes is not None
                     else "controller.rbf.nodes")
            count = f"{nodes}" if layout == "diagonal" else f"{nodes}**{inputs}"
            raise ValueError(
                f"{where}: {layout} layout gives {count} centres in the {which} network "
                f"(max {MAX_RBF_CENTRES})"
            )


# ---------------------------------------------------------------- packing


def rbf_centres(nodes: int, span: list[float], layout: str) -> np.ndarray:
    """Centres c_j: ``diagonal`` (nodes x inputs) or ``grid`` (nodes**inputs x inputs)."""
    axis = np.linspace(-1.0, 1.0, nodes) if nodes > 1 else np.zeros(1)
    span_arr = np.asarray(span, dtype=np.float64)
    if layout == "diagonal":
        return np.ascontiguousarray(axis[:, None] * span_arr[None, :])
    grid = np.array(list(itertools.product(axis, repeat=len(span))), dtype=np.float64)
    if grid.shape[0] > MAX_RBF_CENTRES:
        raise SpecError(f"controller.rbf: grid layout gives {grid.shape[0]} centres "
                        f"(max {MAX_RBF_CENTRES})")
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


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    cp = np.zeros((ROWS, n))
    for row, name in (
        (H1, "h1"), (KAPPA_L, "kappa_l"), (H3, "h3"), (KAPPA_R, "kappa_r"), (ALPHA3, "alpha3"),
        (ALPHA4, "alpha4"), (ETA3, "eta3"), (ETA4, "eta4"), (F_L, "F_l"), (ETA_L, "eta_l"),
        (F_R, "F_r"), (ETA_R, "eta_r"), (TAU_FILTER, "tau_filter"),
    ):
        cp[row] = getattr(ctrl, name)
    if ctrl.adaptation_gains == "normalised":
        cp[F_L] = normalised_link_gains(spec, n, x0_plant)
    cp[KP] = per_joint(ctrl.kp, n, "controller.kp")
    cp[KD] = per_joint(ctrl.kd, n, "controller.kd")
    cl, bl, w0l = _net(ctrl.rbf, "link", 3 * n)
    cr, br, w0r = _net(ctrl.rbf, "motor", 4 * n)
    cp[WIDTH_L] = bl
    cp[WIDTH_R] = br
    nl, nr = cl.shape[0], cr.shape[0]
    params = np.concatenate([cp.ravel(), cl.ravel(), cr.ravel()])
    states = [s for base in STATES for s in joint_names(base, n)]
    states += [f"W_link[{j}]_{i + 1}" for j in range(nl) for i in range(n)]
    states += [f"W_motor[{j}]_{i + 1}" for j in range(nr) for i in range(n)]
    signals = [s for base in SIGNALS for s in joint_names(base, n)] + list(SCALAR_SIGNALS)
    # observers start at the measured positions and the given velocity estimates
    x0p = np.asarray(x0_plant)
    z0 = np.concatenate([
        x0p[0:n], per_joint(ctrl.dq_link_hat0, n, "controller.dq_link_hat0"),
        x0p[2 * n: 3 * n], per_joint(ctrl.dq_motor_hat0, n, "controller.dq_motor_hat0"),
    ])
    on = ctrl.rbf.enabled
    x0 = np.concatenate([z0, np.zeros(3 * n), np.full(nl * n, w0l if on else 0.0),
                         np.full(nr * n, w0r if on else 0.0)])
    return Packed(
        params=params, x0=x0, states=states, signals=signals,
        ints=[nl, nr, int(ctrl.adaptation_error == "true"), int(on), ROWS * n,
              ROWS * n + cl.size],
        work=2 * n * n + 18 * n + nl + nr,
        rank_one=rank_one_groups(n, nl, nr) if on else [],
    )


def rank_one_groups(n: int, nl: int, nr: int) -> list[tuple[int, int, int, int]]:
    """The weights of joint i reach the loop only through the network output
    E^_i = sum_j W[j, i] psi_j (and each through its own rate): one rank-one group per
    network and joint, coefficients psi (left in the scratch by output, at PSIL and
    PSIR, see there). (first state, count, stride, scratch offset), relative."""
    wl = 7 * n  # W_link[j]_i at 7 n + j n + i (STATES, then W row-major)
    wr = wl + nl * n
    psil = 18 * n + 2 * n * n
    return ([(wl + i, nl, n, psil) for i in range(n)]
            + [(wr + i, nr, n, psil + nl) for i in range(n)])


def centres(params: np.ndarray, ints: list[int], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The link and motor centre matrices out of a packed parameter block."""
    nl, nr, _, _, ocl, ocr = ints
    return (params[ocl: ocl + nl * 3 * n].reshape(nl, 3 * n),
            params[ocr: ocr + nr * 4 * n].reshape(nr, 4 * n))


def init_state(x, evaluate, state_index, signal_index, n) -> None:
    """The torque filter starts at the initial torque (fixed point of the loop)."""
    for _ in range(50):
        y = evaluate(x)
        for i in range(1, n + 1):
            x[state_index(f"proposed.tau_f_{i}")] = y[signal_index(f"tau_{i}")]


def extra_columns(cols: dict, n: int) -> None:
    """Observer errors for the tables and figures (true minus estimated velocity)."""
    for i in range(1, n + 1):
        cols[f"proposed.dq_link_err_{i}"] = cols[f"dq_link_{i}"] - cols[f"proposed.dq_link_hat_{i}"]
        cols[f"proposed.dq_motor_err_{i}"] = (
            cols[f"dq_motor_{i}"] - cols[f"proposed.dq_motor_hat_{i}"]
        )


def normalised_link_gains(spec, n: int, x0_plant) -> np.ndarray:
    """Per-joint F_l putting the surrogate loop's exact margin at ``target_margin`` on the
    nominal model at q0, with the bound |psi|^2 <= nodes (each Gaussian is at most 1):
    each joint's gain from its diagonal entry (D^-1)_ii (fjrun.stability.normalised_gain)
    sets the shape, then one common factor puts the coupled loop's margin
    (fjrun.stability.coupled_margin, eigenvalues) at the target (docs/reproduction.md)."""
    import importlib

    from fjrun.stability import coupled_margin, normalised_gain

    ctrl = spec.controller
    # the plant spec's own module (its kind's block), not through the registry
    plant_mod = importlib.import_module(type(spec.plant).__module__)
    params = np.ascontiguousarray(plant_mod.pack(spec.plant, n, actual=False), dtype=np.float64)
    M = np.empty(n * n)
    w = np.empty(max(1, plant_mod.work_size(n)))
    q0 = np.ascontiguousarray(np.asarray(x0_plant, dtype=np.float64)[0:n])
    plant_mod.mass_matrix(params, 0, q0, 0, n, M, 0, w, 0)
    Dinv = np.linalg.inv(M.reshape(n, n))
    nodes = float(_net(ctrl.rbf, "link", 3 * n)[0].shape[0])
    F = np.asarray(normalised_gain(ctrl.target_margin, ctrl.h1, ctrl.kappa_l, np.diag(Dinv),
                                   nodes, ctrl.eta_l), dtype=np.float64)
    # the margin is the factor on F at which the loop loses stability: scaling F by
    # c divides it by c, exactly
    m = coupled_margin(Dinv, ctrl.h1, ctrl.kappa_l, F, ctrl.eta_l, nodes)
    return F * (m / ctrl.target_margin)


def problem_columns(problem, cols: dict) -> None:
    """The surrogate adaptation loop's margin along the run (fjrun.stability)."""
    from fjrun.stability import margin_columns

    margin_columns(problem, cols)


# ------------------------------------------- hooks of the generic modules


def run_metrics(table) -> dict[str, float]:
    """Metrics of this controller's own columns (fjrun.metrics): the surrogate adaptation
    loop's margin where stored, the smallest exact (coupled) one, then per mode (1 =
    the weakest)."""
    out: dict[str, float] = {}
    if "proposed.adapt_margin" in table.columns:
        out["adapt_margin_min"] = float(np.min(table["proposed.adapt_margin"]))
    for c in table.columns:
        if c.startswith("proposed.adapt_margin_mode_"):
            out[f"adapt_margin_min_{c.rsplit('_', 1)[1]}"] = float(np.min(table[c]))
    return out


def metric_names(n: int) -> list[str]:
    """The names :func:`run_metrics` may add for n joints (objectives, constraints)."""
    return ["adapt_margin_min"] + [f"adapt_margin_min_{i}" for i in range(1, n + 1)]


def measures_text(ctrl) -> str | None:
    """The comparison tables' "measures" cell where the module's default does not say it
    (the paper's literal reading adapts on the true velocities)."""
    if getattr(ctrl, "adaptation_error", None) == "true":
        return "q_l, q_r (+ true velocities in adaptation: not implementable)"
    return None


def legend_label(reading) -> str | None:
    """The figure legend of a run of this kind where its reading is not the default."""
    if reading in (None, "", "surrogate"):
        return None
    # reading() labels the paper's literal reading "true (not implementable ...)"
    return f"proposed, {reading} reading"


def initial_report(problem):
    """``fjrun validate``'s check of this controller (fjrun.checks): the surrogate link
    loop's margins at the initial state of the built problem (None where the loop
    does not exist: the true reading)."""
    import numpy as np

    from fjrun.stability import _link_net, _packed_F_l, applies, psi_squared, report

    spec = problem.spec
    if not applies(spec):
        return None
    n = problem.n
    ctrl = spec.controller
    x0 = problem.x0
    q = x0[0:n]
    z1 = np.array([x0[problem.state_index(f"proposed.z1_{i}")] for i in range(1, n + 1)])
    z2 = np.array([x0[problem.state_index(f"proposed.z2_{i}")] for i in range(1, n + 1)])
    xin = np.concatenate([q, z2 + ctrl.kappa_l * (q - z1), x0[2 * n: 3 * n]])
    centres, width = _link_net(problem)
    psi2 = float(psi_squared(centres, width, xin)[0])
    plant = problem.blocks["plant"]
    M = np.empty(n * n)
    w = np.empty(max(1, plant.module.work_size(n)))
    plant.module.mass_matrix(problem.fp, plant.po, np.ascontiguousarray(q), 0, n, M, 0, w, 0)
    Dinv = np.linalg.inv(M.reshape(n, n))
    return report("link", Dinv, ctrl.h1, ctrl.kappa_l, _packed_F_l(problem), ctrl.eta_l, psi2)


# ------------------------------------------------------------ compiled


@jit
def rbf_flat(xin, oin, m, c, oc, nodes, width, psi, op):
    """rbf with the centres (nodes x m, row-major) at c[oc:] (the hot path's form)."""
    inv = 1.0 / (2.0 * width * width)
    for j in range(nodes):
        d2 = 0.0
        for k in range(m):
            d = xin[oin + k] - c[oc + j * m + k]
            d2 += d * d
        a = d2 * inv
        # exp(-a) is below the smallest normal double for a > 708: return the 0 it
        # rounds to without glibc's slow underflow path (errno, ~10x the cost)
        psi[op + j] = math.exp(-a) if a < 708.0 else 0.0


@jit
def rbf(xin, oin, m, centres, width, psi, op):
    """psi_j = exp(-|x - c_j|^2 / (2 b^2)), Gaussian RBF layer; x = xin[oin : oin + m],
    centres a (nodes x m) array."""
    inv = 1.0 / (2.0 * width * width)
    for j in range(centres.shape[0]):
        d2 = 0.0
        for k in range(m):
            d = xin[oin + k] - centres[j, k]
            d2 += d * d
        a = d2 * inv
        psi[op + j] = math.exp(-a) if a < 708.0 else 0.0


@jit
def net_out(W, oW, psi, op, nodes, n, out, o):
    """out = W^T psi, W stored row-major as (nodes x n) at W[oW:]."""
    for i in range(n):
        out[o + i] = 0.0
    for j in range(nodes):
        for i in range(n):
            out[o + i] += W[oW + j * n + i] * psi[op + j]


@jit
def output(t, x, dx, y, w, it, fp, b):
    """Observer outputs, networks, (24), (26)-(32): signals and y[tau_cmd].

    Positions from the measurement; q_ld, dq_ld from y, ddq_ld from w[W_REF:];
    the true velocities (NaN in the surrogate reading) from the measurement.
    Leaves x~1, x~3, the adaptation errors, D, C x^2, G and psi in its scratch
    for update. Offsets, no slices, nothing allocated.
    """
    n = it[IT_N]
    pb = it[IT_PLANT]
    model = plant_model(it)
    pn = it[pb + B_PO]
    okw = it[pb + B_EXTRA + EX_KIND_WORK]
    po = it[b + B_PO]
    nl = it[b + B_EXTRA + EX_NL]
    nr = it[b + B_EXTRA + EX_NR]
    true_reading = it[b + B_EXTRA + EX_READING] != 0
    use_nn = it[b + B_EXTRA + EX_RBF] != 0
    ocl = po + it[b + B_EXTRA + EX_CL]
    ocr = po + it[b + B_EXTRA + EX_CR]
    om = it[IT_WMEAS]
    X1, V2, X3, V4 = om, om + n, om + 2 * n, om + 3 * n
    xo = it[b + B_XO]
    Z1, Z2, Z3, Z4 = xo, xo + n, xo + 2 * n, xo + 3 * n
    X3F, X4F, TAUF = xo + 4 * n, xo + 5 * n, xo + 6 * n
    WL = xo + 7 * n
    WR = WL + nl * n
    yc = it[b + B_YO]
    XH2, XH4 = yc + n, yc + 3 * n
    TAUL, X3D, X4D, S3, S4 = yc + 4 * n, yc + 5 * n, yc + 6 * n, yc + 7 * n, yc + 8 * n
    EL, ER = yc + 9 * n, yc + 10 * n
    QD, DQD, TAUCMD = Y_QREF * n, Y_DQREF * n, Y_TAUCMD * n
    DDQD = W_REF
    o = it[b + B_WO]
    XT1, XT3, E2, E4, C = o, o + n, o + 2 * n, o + 3 * n, o + 4 * n
    G, R, V = o + 5 * n, o + 6 * n, o + 7 * n
    INL = o + 10 * n
    INR = INL + 3 * n
    MM = INR + 4 * n
    AA = MM + n * n
    PSIL = AA + n * n + n
    PSIR = PSIL + nl

    for i in range(n):
        # (14), (19) observer outputs from measured positions only
        w[XT1 + i] = w[X1 + i] - x[Z1 + i]  # x~1 = x1 - z1
        y[XH2 + i] = x[Z2 + i] + fp[po + KAPPA_L * n + i] * w[XT1 + i]  # x^2 = z2 + kappa_l x~1
        w[XT3 + i] = w[X3 + i] - x[Z3 + i]  # x~3 = x3 - z3
        y[XH4 + i] = x[Z4 + i] + fp[po + KAPPA_R * n + i] * w[XT3 + i]  # x^4 = z4 + kappa_r x~3
        y[EL + i] = 0.0
        y[ER + i] = 0.0
    for j in range(nl + nr):
        w[PSIL + j] = 0.0

    # RBF networks: E^ = W^T psi(x^), x^l = (x1, x^2, x3), x^r = (x1, x3, x^4, tau_f)
    if use_nn:
        for i in range(n):
            w[INL + i] = w[X1 + i]
            w[INL + n + i] = y[XH2 + i]
            w[INL + 2 * n + i] = w[X3 + i]
            w[INR + i] = w[X1 + i]
            w[INR + n + i] = w[X3 + i]
            w[INR + 2 * n + i] = y[XH4 + i]
            w[INR + 3 * n + i] = x[TAUF + i]
        rbf_flat(w, INL, 3 * n, fp, ocl, nl, fp[po + WIDTH_L * n], w, PSIL)
        net_out(x, WL, w, PSIL, nl, n, y, EL)
        rbf_flat(w, INR, 4 * n, fp, ocr, nr, fp[po + WIDTH_R * n], w, PSIR)
        net_out(x, WR, w, PSIR, nr, n, y, ER)

    # (24) rigid-link law with NN compensation, the "virtually applied torque":
    # tau_l = D(x1) [ddq_ld - KP (x1 - q_ld) - KD (x^2 - dq_ld)] + C(x1, x^2) x^2 + G(x1) + W_l^T psi
    mass_and_bias(model, fp, pn, w, X1, y, XH2, n, w, MM, w, C, w, G, w, okw)
    for i in range(n):
        w[R + i] = (w[DDQD + i] - fp[po + KP * n + i] * (w[X1 + i] - y[QD + i])
                    - fp[po + KD * n + i] * (y[XH2 + i] - y[DQD + i]))
    matvec(w, MM, w, R, n, w, V)
    for i in range(n):
        K = fp[pn + P_K * n + i]
        J = fp[pn + P_J * n + i]
        y[TAUL + i] = w[V + i] + w[C + i] + w[G + i] + y[EL + i]
        # (26) desired motor position x3d = x1 + K^-1 tau_l
        y[X3D + i] = w[X1 + i] + y[TAUL + i] / K
        # (27)-(28) first DSC filter alpha3 dx3f + x3f = x3d, surface S3 = x3 - x3f
        dx3f = (y[X3D + i] - x[X3F + i]) / fp[po + ALPHA3 * n + i]
        y[S3 + i] = w[X3 + i] - x[X3F + i]
        # (29) virtual motor velocity x4d = -eta3 S3 + (x3d - x3f) / alpha3
        y[X4D + i] = -fp[po + ETA3 * n + i] * y[S3 + i] + dx3f
        # (30)-(31) second DSC filter and surface S4 = x^4 - x4f (on the estimate x^4)
        dx4f = (y[X4D + i] - x[X4F + i]) / fp[po + ALPHA4 * n + i]
        y[S4 + i] = y[XH4 + i] - x[X4F + i]
        dx[X3F + i] = dx3f
        dx[X4F + i] = dx4f
        # adaptation errors: the paper's x~2, x~4 or their measurable stand-ins H1 x~1, H3 x~3
        h1 = fp[po + H1 * n + i]
        h3 = fp[po + H3 * n + i]
        kr = fp[po + KAPPA_R * n + i]
        if true_reading:
            w[E2 + i] = w[V2 + i] - y[XH2 + i]
            w[E4 + i] = w[V4 + i] - y[XH4 + i]
        else:
            w[E2 + i] = h1 * w[XT1 + i]
            w[E4 + i] = h3 * w[XT3 + i]
        H4 = 1.0 + kr * h3 * J
        # (32) motor torque; in the surrogate reading e4 - H3 x~3 = 0, the unmeasured term drops
        y[TAUCMD + i] = (
            -K * (w[X1 + i] - w[X3 + i])
            - H4 * w[XT3 + i]
            - J * kr * (w[E4 + i] - h3 * w[XT3 + i])
            + y[ER + i]
            + J * (dx4f - fp[po + ETA4 * n + i] * y[S4 + i])
        )


@jit
def update(t, x, dx, y, w, it, fp, b):
    """Observer (13), (18), torque filter and adaptive laws (25), (33): dx[xo:].

    Uses the applied torque y[tau] and what output left in the scratch.
    """
    n = it[IT_N]
    pb = it[IT_PLANT]
    pn = it[pb + B_PO]
    po = it[b + B_PO]
    nl = it[b + B_EXTRA + EX_NL]
    nr = it[b + B_EXTRA + EX_NR]
    use_nn = it[b + B_EXTRA + EX_RBF] != 0
    om = it[IT_WMEAS]
    X1, X3 = om, om + 2 * n
    xo = it[b + B_XO]
    Z1, Z2, Z3, Z4 = xo, xo + n, xo + 2 * n, xo + 3 * n
    TAUF = xo + 6 * n
    WL = xo + 7 * n
    WR = WL + nl * n
    yc = it[b + B_YO]
    QH1, XH2, QH3, XH4 = yc, yc + n, yc + 2 * n, yc + 3 * n
    EL, ER, YTAUF = yc + 9 * n, yc + 10 * n, yc + 11 * n
    TAU = Y_TAU * n
    o = it[b + B_WO]
    XT1, XT3, E2, E4, C = o, o + n, o + 2 * n, o + 3 * n, o + 4 * n
    G, R, V, DZ2, RS = o + 5 * n, o + 6 * n, o + 7 * n, o + 8 * n, o + 9 * n
    INL = o + 10 * n
    INR = INL + 3 * n
    MM = INR + 4 * n
    AA = MM + n * n
    PSIL = AA + n * n + n
    PSIR = PSIL + nl

    # (13) link observer: D dz2 = K (x3 - x1) + H2 x~1 - C x^2 - G - W_l^T psi,
    # with H2 x~1 = x~1 + kappa_l h1 D x~1
    for i in range(n):
        w[R + i] = fp[po + KAPPA_L * n + i] * fp[po + H1 * n + i] * w[XT1 + i]
    matvec(w, MM, w, R, n, w, V)
    for i in range(n):
        w[RS + i] = (fp[pn + P_K * n + i] * (w[X3 + i] - w[X1 + i]) + w[XT1 + i] + w[V + i]
                     - w[C + i] - w[G + i] - y[EL + i])
    solve_small(w, MM, w, RS, n, w, DZ2, w, AA)
    for i in range(n):
        K = fp[pn + P_K * n + i]
        J = fp[pn + P_J * n + i]
        h1 = fp[po + H1 * n + i]
        h3 = fp[po + H3 * n + i]
        H4 = 1.0 + fp[po + KAPPA_R * n + i] * h3 * J
        dx[Z1 + i] = y[XH2 + i] + h1 * w[XT1 + i]  # (13) dz1 = x^2 + H1 x~1
        dx[Z2 + i] = w[DZ2 + i]
        dx[Z3 + i] = y[XH4 + i] + h3 * w[XT3 + i]  # (18) dz3 = x^4 + H3 x~3
        # (18) motor observer: J dz4 = tau + H4 x~3 + K (x1 - x3) - W_r^T psi
        dx[Z4 + i] = (y[TAU + i] + H4 * w[XT3 + i] + K * (w[X1 + i] - w[X3 + i]) - y[ER + i]) / J
        # low-pass filter tau -> tau_f breaking the algebraic loop through x^r
        dx[TAUF + i] = (y[TAU + i] - x[TAUF + i]) / fp[po + TAU_FILTER * n + i]
    # (25), (33) adaptive laws with sigma-modification:
    # dW_l = -F_l (psi_l x~2^T + eta_l W_l), dW_r = -F_r (psi_r x~4^T + eta_r W_r)
    nw = 0.0
    for j in range(nl):
        for i in range(n):
            wv = x[WL + j * n + i]
            dx[WL + j * n + i] = (
                -fp[po + F_L * n + i] * (w[PSIL + j] * w[E2 + i] + fp[po + ETA_L * n + i] * wv)
                if use_nn else 0.0
            )
            nw += wv * wv
    nwr = 0.0
    for j in range(nr):
        for i in range(n):
            wv = x[WR + j * n + i]
            dx[WR + j * n + i] = (
                -fp[po + F_R * n + i] * (w[PSIR + j] * w[E4 + i] + fp[po + ETA_R * n + i] * wv)
                if use_nn else 0.0
            )
            nwr += wv * wv

    for i in range(n):
        y[QH1 + i] = x[Z1 + i]
        y[QH3 + i] = x[Z3 + i]
        y[YTAUF + i] = x[TAUF + i]
    y[yc + 12 * n] = math.sqrt(nw)
    y[yc + 12 * n + 1] = math.sqrt(nwr)
