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

Parameters: the per-joint rows of :data:`PARAM_ROWS` (n each), then the link centres
(N_l x 3n) and the motor centres (N_r x 4n), row-major. Every field of the
parameters, states, signals and scratch is declared once, in :data:`LAYOUT`
(fjrun.blocks.fields); the kernels read its offsets from the block's row.
"""

from __future__ import annotations

import itertools
import math
from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    B_EXTRA,
    B_PO,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    M_DQ_LINK,
    M_DQ_MOTOR,
    M_Q_LINK,
    M_Q_MOTOR,
    P_J,
    P_K,
    W_REF,
    Y_DQREF,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
)
from fjrun.blocks.linalg import matvec, solve_small
from fjrun.blocks.plants.dispatch import mass_and_bias, nominal_plant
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

# the per-joint parameter rows (n each), in their packed order
PARAM_ROWS = ("h1", "kappa_l", "h3", "kappa_r", "alpha3", "alpha4", "eta3", "eta4", "F_l",
              "eta_l", "F_r", "eta_r", "kp", "kd", "tau_filter", "width_l", "width_r")
# extra ints of the controller row: the centre counts N_l, N_r and two switches
EX_NL, EX_NR, EX_READING, EX_RBF = range(4)
INTS = ("nl", "nr", "reading", "rbf")
LAYOUT = Layout(
    INTS,
    params={
        **{r: "n" for r in PARAM_ROWS},
        "centres_link": "nl * 3 * n",  # c_j of the link network, (N_l x 3n) row-major
        "centres_motor": "nr * 4 * n",  # c_j of the motor network, (N_r x 4n) row-major
    },
    states={
        **{s: "n" for s in STATES},
        "W_link": "nl * n",  # W_l, (N_l x n) row-major
        "W_motor": "nr * n",  # W_r, (N_r x n) row-major
    },
    signals={**{s: "n" for s in SIGNALS}, **{s: "1" for s in SCALAR_SIGNALS}},
    scratch={  # output leaves x~1, x~3, the adaptation errors, D, C x^2, G and psi for update
        "xt1": "n",  # x~1 = x1 - z1
        "xt3": "n",  # x~3 = x3 - z3
        "e2": "n",  # the link adaptation error (x~2 or H1 x~1)
        "e4": "n",  # the motor adaptation error (x~4 or H3 x~3)
        "coriolis": "n",  # C(x1, x^2) x^2
        "gravity": "n",  # G(x1)
        "rhs": "n",  # the vector D multiplies
        "mass_rhs": "n",  # D times it
        "dz2": "n",  # the link observer's dz2
        "rhs_link": "n",  # the right-hand side of D dz2 = ...
        # the link network's input x^l = (x1, x^2, x3), read as one vector from in_link_ql
        "in_link_ql": "n", "in_link_dql": "n", "in_link_qr": "n",
        # the motor network's input x^r = (x1, x3, x^4, tau_f), one vector from in_motor_ql
        "in_motor_ql": "n", "in_motor_qr": "n", "in_motor_dqr": "n", "in_motor_tau": "n",
        "mass": "n * n",  # D(x1), row-major
        "solve": "n * n + n",  # solve_small's scratch
        "psi_link": "nl",  # psi_l(x^l)
        "psi_motor": "nr",  # psi_r(x^r)
    },
)
P, X, Y, W = LAYOUT.slots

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
    cl, bl, w0l = _net(ctrl.rbf, "link", 3 * n)
    cr, br, w0r = _net(ctrl.rbf, "motor", 4 * n)
    nl, nr = cl.shape[0], cr.shape[0]
    # each row from the spec field of its name (the widths from the networks, below)
    values = {r: getattr(ctrl, r) for r in PARAM_ROWS if r not in ("width_l", "width_r")}
    if ctrl.adaptation_gains == "normalised":
        values["F_l"] = normalised_link_gains(spec, n, x0_plant)
    values["kp"] = per_joint(ctrl.kp, n, "controller.kp")
    values["kd"] = per_joint(ctrl.kd, n, "controller.kd")
    values["width_l"], values["width_r"] = bl, br
    values["centres_link"], values["centres_motor"] = cl.ravel(), cr.ravel()
    dims = {"n": n, "nl": nl, "nr": nr}
    params = np.zeros(LAYOUT.size("params", **dims))
    sizes = LAYOUT.sizes("params", **dims)
    for name, o in LAYOUT.offsets("params", **dims).items():
        params[o: o + sizes[name]] = values[name]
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
        ints=[nl, nr, int(ctrl.adaptation_error == "true"), int(on)],
        work=LAYOUT.size("scratch", **dims),
        rank_one=rank_one_groups(n, nl, nr) if on else [],
        dims={"nl": nl, "nr": nr},
    )


def rank_one_groups(n: int, nl: int, nr: int) -> list[tuple[int, int, int, int]]:
    """The weights of joint i reach the loop only through the network output
    E^_i = sum_j W[j, i] psi_j (and each through its own rate): one rank-one group per
    network and joint, coefficients psi (left in the scratch by output).

    Returns
    -------
    list of (int, int, int, int)
        (first state, count, stride, scratch offset), relative to the block's states
        and scratch (:data:`LAYOUT`'s ``W_link``, ``W_motor``, ``psi_link``, ``psi_motor``).
    """
    xs = LAYOUT.offsets("states", n=n, nl=nl, nr=nr)
    ws = LAYOUT.offsets("scratch", n=n, nl=nl, nr=nr)
    return ([(xs["W_link"] + i, nl, n, ws["psi_link"]) for i in range(n)]
            + [(xs["W_motor"] + i, nr, n, ws["psi_motor"]) for i in range(n)])


def centres(params: np.ndarray, ints: list[int], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The link and motor centre matrices out of a packed parameter block.

    Parameters
    ----------
    params : ndarray
        The controller's packed parameters (``Packed.params``).
    ints : list of int
        Its own extra ints (``Packed.ints``, in the order of :data:`INTS`).
    n : int
        The joints.

    Returns
    -------
    (ndarray, ndarray)
        The link centres (N_l x 3n) and the motor centres (N_r x 4n).
    """
    nl, nr = int(ints[EX_NL]), int(ints[EX_NR])
    o = LAYOUT.offsets("params", n=n, nl=nl, nr=nr)
    ocl, ocr = o["centres_link"], o["centres_motor"]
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


# output's three parts, inlined into it: as calls, passing each array as a struct,
# they cost about 4 % more instructions per evaluation of the paper's robust run
@jit(inline=True)
def observer_outputs(t, x, dx, y, w, it, fp, b):
    """(14), (19) observer outputs x^2, x^4 and the RBF networks' outputs E^_l, E^_r.

    Leaves x~1, x~3 and psi in the scratch (fields: :data:`LAYOUT`).
    """
    n = it[IT_N]
    nl = it[b + B_EXTRA + EX_NL]
    nr = it[b + B_EXTRA + EX_NR]
    use_nn = it[b + B_EXTRA + EX_RBF] != 0
    om = it[IT_WMEAS]
    X1, X3 = om + M_Q_LINK * n, om + M_Q_MOTOR * n
    Z1, Z2, Z3, Z4 = it[b + X.z1], it[b + X.z2], it[b + X.z3], it[b + X.z4]
    TAUF, WL, WR = it[b + X.tau_f], it[b + X.W_link], it[b + X.W_motor]
    XH2, XH4 = it[b + Y.dq_link_hat], it[b + Y.dq_motor_hat]
    EL, ER = it[b + Y.E_link_hat], it[b + Y.E_motor_hat]
    KL, KR = it[b + P.kappa_l], it[b + P.kappa_r]
    XT1, XT3 = it[b + W.xt1], it[b + W.xt3]
    INL, INL2, INL3 = it[b + W.in_link_ql], it[b + W.in_link_dql], it[b + W.in_link_qr]
    INR, INR2 = it[b + W.in_motor_ql], it[b + W.in_motor_qr]
    INR3, INR4 = it[b + W.in_motor_dqr], it[b + W.in_motor_tau]
    PSIL, PSIR = it[b + W.psi_link], it[b + W.psi_motor]

    for i in range(n):
        # (14), (19) observer outputs from measured positions only
        w[XT1 + i] = w[X1 + i] - x[Z1 + i]  # x~1 = x1 - z1
        y[XH2 + i] = x[Z2 + i] + fp[KL + i] * w[XT1 + i]  # x^2 = z2 + kappa_l x~1
        w[XT3 + i] = w[X3 + i] - x[Z3 + i]  # x~3 = x3 - z3
        y[XH4 + i] = x[Z4 + i] + fp[KR + i] * w[XT3 + i]  # x^4 = z4 + kappa_r x~3
        y[EL + i] = 0.0
        y[ER + i] = 0.0
    for j in range(nl):
        w[PSIL + j] = 0.0
    for j in range(nr):
        w[PSIR + j] = 0.0

    # RBF networks: E^ = W^T psi(x^), x^l = (x1, x^2, x3), x^r = (x1, x3, x^4, tau_f)
    if use_nn:
        for i in range(n):
            w[INL + i] = w[X1 + i]
            w[INL2 + i] = y[XH2 + i]
            w[INL3 + i] = w[X3 + i]
            w[INR + i] = w[X1 + i]
            w[INR2 + i] = w[X3 + i]
            w[INR3 + i] = y[XH4 + i]
            w[INR4 + i] = x[TAUF + i]
        rbf_flat(w, INL, 3 * n, fp, it[b + P.centres_link], nl, fp[it[b + P.width_l]], w, PSIL)
        net_out(x, WL, w, PSIL, nl, n, y, EL)
        rbf_flat(w, INR, 4 * n, fp, it[b + P.centres_motor], nr, fp[it[b + P.width_r]], w,
                 PSIR)
        net_out(x, WR, w, PSIR, nr, n, y, ER)


@jit(inline=True)
def link_law_and_surfaces(t, x, dx, y, w, it, fp, b):
    """(24) the rigid-link law tau_l and (26)-(31) the DSC filters and surfaces.

    Leaves D, C x^2 and G in the scratch, the filters' rates in dx (fields:
    :data:`LAYOUT`).
    """
    n = it[IT_N]
    model, po_nom, okw = nominal_plant(it)
    om = it[IT_WMEAS]
    X1, X3 = om + M_Q_LINK * n, om + M_Q_MOTOR * n
    X3F, X4F = it[b + X.x3f], it[b + X.x4f]
    XH2, XH4, EL = it[b + Y.dq_link_hat], it[b + Y.dq_motor_hat], it[b + Y.E_link_hat]
    TAUL, X3D, X4D = it[b + Y.tau_l], it[b + Y.x3d], it[b + Y.x4d]
    S3, S4 = it[b + Y.S3], it[b + Y.S4]
    KP, KD = it[b + P.kp], it[b + P.kd]
    A3, A4, E3 = it[b + P.alpha3], it[b + P.alpha4], it[b + P.eta3]
    QD, DQD = Y_QREF * n, Y_DQREF * n
    DDQD = W_REF
    C, G, R, V = it[b + W.coriolis], it[b + W.gravity], it[b + W.rhs], it[b + W.mass_rhs]
    MM = it[b + W.mass]

    # (24) rigid-link law with NN compensation, the "virtually applied torque":
    # tau_l = D(x1) [ddq_ld - KP (x1 - q_ld) - KD (x^2 - dq_ld)] + C(x1, x^2) x^2 + G(x1) + W_l^T psi
    mass_and_bias(model, fp, po_nom, w, X1, y, XH2, n, w, MM, w, C, w, G, w, okw)
    for i in range(n):
        w[R + i] = (w[DDQD + i] - fp[KP + i] * (w[X1 + i] - y[QD + i])
                    - fp[KD + i] * (y[XH2 + i] - y[DQD + i]))
    matvec(w, MM, w, R, n, w, V)
    for i in range(n):
        K = fp[po_nom + P_K * n + i]
        y[TAUL + i] = w[V + i] + w[C + i] + w[G + i] + y[EL + i]
        # (26) desired motor position x3d = x1 + K^-1 tau_l
        y[X3D + i] = w[X1 + i] + y[TAUL + i] / K
        # (27)-(28) first DSC filter alpha3 dx3f + x3f = x3d, surface S3 = x3 - x3f
        dx3f = (y[X3D + i] - x[X3F + i]) / fp[A3 + i]
        y[S3 + i] = w[X3 + i] - x[X3F + i]
        # (29) virtual motor velocity x4d = -eta3 S3 + (x3d - x3f) / alpha3
        y[X4D + i] = -fp[E3 + i] * y[S3 + i] + dx3f
        # (30)-(31) second DSC filter and surface S4 = x^4 - x4f (on the estimate x^4)
        dx4f = (y[X4D + i] - x[X4F + i]) / fp[A4 + i]
        y[S4 + i] = y[XH4 + i] - x[X4F + i]
        dx[X3F + i] = dx3f
        dx[X4F + i] = dx4f


@jit(inline=True)
def motor_torque(t, x, dx, y, w, it, fp, b):
    """The adaptation errors and (32) the motor torque y[tau_cmd].

    Reads what :func:`observer_outputs` and :func:`link_law_and_surfaces` left; leaves
    the adaptation errors in the scratch (fields: :data:`LAYOUT`).
    """
    n = it[IT_N]
    po_nom = it[it[IT_PLANT] + B_PO]  # the nominal plant
    true_reading = it[b + B_EXTRA + EX_READING] != 0
    om = it[IT_WMEAS]
    X1, V2 = om + M_Q_LINK * n, om + M_DQ_LINK * n
    X3, V4 = om + M_Q_MOTOR * n, om + M_DQ_MOTOR * n
    X4F = it[b + X.x4f]
    XH2, XH4, ER = it[b + Y.dq_link_hat], it[b + Y.dq_motor_hat], it[b + Y.E_motor_hat]
    S4 = it[b + Y.S4]
    H1, H3, KR, E4G = it[b + P.h1], it[b + P.h3], it[b + P.kappa_r], it[b + P.eta4]
    TAUCMD = Y_TAUCMD * n
    XT1, XT3, E2, E4 = it[b + W.xt1], it[b + W.xt3], it[b + W.e2], it[b + W.e4]
    for i in range(n):
        K = fp[po_nom + P_K * n + i]
        J = fp[po_nom + P_J * n + i]
        dx4f = dx[X4F + i]
        # adaptation errors: the paper's x~2, x~4 or their measurable stand-ins H1 x~1, H3 x~3
        h1 = fp[H1 + i]
        h3 = fp[H3 + i]
        kr = fp[KR + i]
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
            + J * (dx4f - fp[E4G + i] * y[S4 + i])
        )


@jit
def output(t, x, dx, y, w, it, fp, b):
    """Observer outputs, networks, (24), (26)-(32): signals and y[tau_cmd].

    Positions from the measurement; q_ld, dq_ld from y, ddq_ld from w[W_REF:];
    the true velocities (NaN in the surrogate reading) from the measurement.
    Leaves x~1, x~3, the adaptation errors, D, C x^2, G and psi in its scratch
    for update. Offsets, no slices, nothing allocated.
    """
    observer_outputs(t, x, dx, y, w, it, fp, b)
    link_law_and_surfaces(t, x, dx, y, w, it, fp, b)
    motor_torque(t, x, dx, y, w, it, fp, b)


@jit
def update(t, x, dx, y, w, it, fp, b):
    """Observer (13), (18), torque filter and adaptive laws (25), (33): dx[xo:].

    Uses the applied torque y[tau] and what output left in the scratch (fields:
    :data:`LAYOUT`).
    """
    n = it[IT_N]
    po_nom = it[it[IT_PLANT] + B_PO]  # the nominal plant
    nl = it[b + B_EXTRA + EX_NL]
    nr = it[b + B_EXTRA + EX_NR]
    use_nn = it[b + B_EXTRA + EX_RBF] != 0
    om = it[IT_WMEAS]
    X1, X3 = om + M_Q_LINK * n, om + M_Q_MOTOR * n
    Z1, Z2, Z3, Z4 = it[b + X.z1], it[b + X.z2], it[b + X.z3], it[b + X.z4]
    TAUF, WL, WR = it[b + X.tau_f], it[b + X.W_link], it[b + X.W_motor]
    QH1, XH2 = it[b + Y.q_link_hat], it[b + Y.dq_link_hat]
    QH3, XH4 = it[b + Y.q_motor_hat], it[b + Y.dq_motor_hat]
    EL, ER, YTAUF = it[b + Y.E_link_hat], it[b + Y.E_motor_hat], it[b + Y.tau_f]
    H1, H3, KL, KR = it[b + P.h1], it[b + P.h3], it[b + P.kappa_l], it[b + P.kappa_r]
    FL, EAL, FR, EAR = it[b + P.F_l], it[b + P.eta_l], it[b + P.F_r], it[b + P.eta_r]
    TF = it[b + P.tau_filter]
    TAU = Y_TAU * n
    XT1, XT3, E2, E4 = it[b + W.xt1], it[b + W.xt3], it[b + W.e2], it[b + W.e4]
    C, G, R, V = it[b + W.coriolis], it[b + W.gravity], it[b + W.rhs], it[b + W.mass_rhs]
    DZ2, RS, MM, AA = it[b + W.dz2], it[b + W.rhs_link], it[b + W.mass], it[b + W.solve]
    PSIL, PSIR = it[b + W.psi_link], it[b + W.psi_motor]

    # (13) link observer: D dz2 = K (x3 - x1) + H2 x~1 - C x^2 - G - W_l^T psi,
    # with H2 x~1 = x~1 + kappa_l h1 D x~1
    for i in range(n):
        w[R + i] = fp[KL + i] * fp[H1 + i] * w[XT1 + i]
    matvec(w, MM, w, R, n, w, V)
    for i in range(n):
        w[RS + i] = (fp[po_nom + P_K * n + i] * (w[X3 + i] - w[X1 + i]) + w[XT1 + i] + w[V + i]
                     - w[C + i] - w[G + i] - y[EL + i])
    solve_small(w, MM, w, RS, n, w, DZ2, w, AA)
    for i in range(n):
        K = fp[po_nom + P_K * n + i]
        J = fp[po_nom + P_J * n + i]
        h1 = fp[H1 + i]
        h3 = fp[H3 + i]
        H4 = 1.0 + fp[KR + i] * h3 * J
        dx[Z1 + i] = y[XH2 + i] + h1 * w[XT1 + i]  # (13) dz1 = x^2 + H1 x~1
        dx[Z2 + i] = w[DZ2 + i]
        dx[Z3 + i] = y[XH4 + i] + h3 * w[XT3 + i]  # (18) dz3 = x^4 + H3 x~3
        # (18) motor observer: J dz4 = tau + H4 x~3 + K (x1 - x3) - W_r^T psi
        dx[Z4 + i] = (y[TAU + i] + H4 * w[XT3 + i] + K * (w[X1 + i] - w[X3 + i]) - y[ER + i]) / J
        # low-pass filter tau -> tau_f breaking the algebraic loop through x^r
        dx[TAUF + i] = (y[TAU + i] - x[TAUF + i]) / fp[TF + i]
    # (25), (33) adaptive laws with sigma-modification:
    # dW_l = -F_l (psi_l x~2^T + eta_l W_l), dW_r = -F_r (psi_r x~4^T + eta_r W_r)
    nw = 0.0
    for j in range(nl):
        for i in range(n):
            wv = x[WL + j * n + i]
            dx[WL + j * n + i] = (
                -fp[FL + i] * (w[PSIL + j] * w[E2 + i] + fp[EAL + i] * wv) if use_nn else 0.0
            )
            nw += wv * wv
    nwr = 0.0
    for j in range(nr):
        for i in range(n):
            wv = x[WR + j * n + i]
            dx[WR + j * n + i] = (
                -fp[FR + i] * (w[PSIR + j] * w[E4 + i] + fp[EAR + i] * wv) if use_nn else 0.0
            )
            nwr += wv * wv

    for i in range(n):
        y[QH1 + i] = x[Z1 + i]
        y[QH3 + i] = x[Z3 + i]
        y[YTAUF + i] = x[TAUF + i]
    y[it[b + Y.W_link_norm]] = math.sqrt(nw)
    y[it[b + Y.W_motor_norm]] = math.sqrt(nwr)
