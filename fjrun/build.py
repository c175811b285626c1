"""spec -> the two tables of the fixed compiled interface: the one place a validated
Experiment becomes a kernel problem.

Each block's module packs its own parameters, states and signals
(:class:`fjrun.blocks.types.Packed`, offsets relative to the block); this
builder places them and computes every offset (it, fp, x, y, w). Derived
quantities (RBF centres, per-joint gain rows, the layouts) are computed here
once, never in the right-hand side.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from fjrun.blocks import registry
from fjrun.blocks.layout import (
    B_EXTRA,
    B_KIND,
    B_PN,
    B_PO,
    B_WN,
    B_WO,
    B_XN,
    B_XO,
    B_YN,
    B_YO,
    BLOCK_ROW,
    COMMON_SIGNALS,
    HOLD_ROWS,
    IT_ACT,
    IT_CTRL,
    IT_FN_SAMPLED_LOOP,
    IT_HEADER,
    IT_N,
    IT_NSIG,
    IT_NW,
    IT_NX,
    IT_NY,
    IT_PLANT,
    IT_SAMPLED,
    IT_SENSOR,
    IT_SIG,
    IT_SMOOTH,
    IT_WMEAS,
    IT_XHOLD,
    PLANT_STATES,
    SAMPLED_EULER,
    SAMPLED_EXACT,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    TERM_COLS,
)
from fjrun.blocks.plants import dispatch as plant_dispatch
from fjrun.blocks.plants import flexible
from fjrun.blocks.signals import term_rows
from fjrun.blocks.types import Packed, joint_names, per_joint
from fjrun.states import _plant_x0, _state_names, atol_vector, state_names

if TYPE_CHECKING:  # the spec imports this module's helpers (fjrun.states), not this module
    from fjrun.spec import Experiment

__all__ = ["Problem", "Block", "build", "state_names", "atol_vector"]


def _binding() -> tuple[int, bool]:
    """What hook addresses are valid for: this process, compiled or plain Python."""
    from fjrun._jit import no_jit

    return (os.getpid(), no_jit())


@dataclass(frozen=True)
class Block:
    """One placed block: its stage, kind, module, row base in it and what it packed."""

    stage: str
    kind: str
    module: ModuleType
    base: int
    packed: Packed
    po: int  # its parameters' offset in fp


@dataclass(frozen=True)
class Problem:
    """Everything the kernels need (it, fp), plus names for every slot."""

    spec: Experiment
    it: np.ndarray
    fp: np.ndarray
    state_names: tuple[str, ...]
    signal_names: tuple[str, ...]
    x0: np.ndarray = field(repr=False)
    atol: np.ndarray = field(repr=False)  # per state: sim.atol, or sim.atol_states' value
    # rank-one column groups of the stiff solver's Jacobian (GROUP_COLS ints a row,
    # absolute offsets in x and w: fjrun.solvers.rosenbrock); none for a sampled loop
    jac_groups: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int64),
                                   repr=False)
    blocks: dict[str, Block] = field(default_factory=dict, repr=False)
    _bound: list = field(default_factory=lambda: [0], repr=False, compare=False)

    def bind(self) -> None:
        """Write this process's hook addresses of every block into ``it``
        (fjrun.blocks.abi; compiles or loads each block's kernels on first use). A
        problem sent to another process is bound again there."""
        from fjrun.blocks.abi import bind_block, bind_hooks

        for stage, b in self.blocks.items():
            bind_block(self.it, b.base, stage, b.module)
        if self.sampled:  # the sampled loop's entry points (compiled for such runs only)
            import fjrun.blocks.sampled as sampled_module

            bind_hooks(self.it, IT_FN_SAMPLED_LOOP, "sampled", sampled_module)
        self._bound[0] = _binding()

    @property
    def args(self) -> tuple:
        """The kernel arguments after (t, x, dx, y, w): (it, fp), bound in this process."""
        if self._bound[0] != _binding():
            self.bind()
        return (self.it, self.fp)

    @property
    def n(self) -> int:
        return int(self.it[IT_N])

    @property
    def sampled(self) -> bool:
        """A sampled-data loop (its held values are the states hold.*)."""
        return int(self.it[IT_SAMPLED]) != 0

    def state_index(self, name: str) -> int:
        return self.state_names.index(name)

    def signal_index(self, name: str) -> int:
        return self.signal_names.index(name)

    def params(self, stage: str) -> np.ndarray:
        """The block's parameter block in fp (a view)."""
        b = self.blocks[stage]
        return self.fp[b.po: b.po + b.packed.params.size]


def _velocities_measured(mod: ModuleType, ctrl) -> bool:
    fn = getattr(mod, "measures_velocity", None)
    if fn is not None:
        return bool(fn(ctrl))
    return bool(getattr(mod, "MEASURES_VELOCITY", False))


def _check_plant(plant_mod: ModuleType, p_nominal, p_actual, n: int) -> None:
    """A plant kind's own check of its packed parameter sets (``check_params``, e.g. a
    kinematic tree's parents before children), refused in one line before any run."""
    check = getattr(plant_mod, "check_params", None)
    if check is None:
        return
    from fjrun.errors import SpecError

    try:
        check(p_nominal, n)
        if p_actual is not p_nominal:
            check(p_actual, n)
    except ValueError as exc:
        raise SpecError(str(exc)) from None


def _stage_kinds(spec: Experiment) -> tuple[str, str, bool]:
    """The actuator and sensor kinds of the loop, and whether it is sampled."""
    imp = spec.implementation
    sampled = imp is not None and imp.sampled
    if sampled:  # sampled-data loop: held measurement and torque
        return "held", "sampled", True
    # the continuous loop's blocks: the spec's choice, else ideal and direct/saturation
    act_kind = (imp.actuator if imp is not None and imp.actuator else
                "saturation" if spec.plant.tau_max is not None else "direct")
    sensor_kind = imp.sensor if imp is not None and imp.sensor else "ideal"
    return act_kind, sensor_kind, False


def _pack_stages(spec: Experiment, n: int, x0_plant, modules: dict[str, ModuleType],
                 sampled: bool) -> dict[str, Packed]:
    """Each block's own packing (the controller's, the sensor's, the actuator's)."""
    ctrl_p = modules["controller"].pack(spec, n, x0_plant)
    velocities = _velocities_measured(modules["controller"], spec.controller)
    if sampled:
        from fjrun.blocks.sampled import sample_count

        samples = sample_count(spec.sim.t_end, float(spec.implementation.rate_hz))
        sensor_p = modules["sensor"].pack(spec, n, velocities, samples)
        act_p = modules["actuator"].pack(spec, n, len(ctrl_p.states))
    else:
        sensor_p = modules["sensor"].pack(spec, n, velocities)
        act_p = modules["actuator"].pack(spec, n)
    return {"controller": ctrl_p, "sensor": sensor_p, "actuator": act_p}


def _float_table(spec: Experiment, n: int, p_nominal, p_actual,
                 packs: dict[str, Packed]) -> tuple[np.ndarray, dict[str, int], int]:
    """fp: the signal terms, the nominal and the true plant sets, the controller's,
    sensor's and actuator's parameters, then the smooth start's [T, q0]; the offset
    of each part, and the number of signal-term rows."""
    sig = np.array(term_rows([
        (SIG_REF, spec.reference.terms),
        (SIG_DIST_LINK, spec.disturbance.link),
        (SIG_DIST_MOTOR, spec.disturbance.motor),
    ]), dtype=np.float64).reshape(-1)
    smooth = np.zeros(0)
    if spec.reference.smooth_start > 0:  # [T, q0 (n)] (fjrun.blocks.smooth)
        smooth = np.array([spec.reference.smooth_start]
                          + per_joint(spec.plant.initial.q_link, n, "plant.initial.q_link"))
    parts = [("sig", sig), ("nominal", p_nominal), ("actual", p_actual)]
    parts += [(stage, np.asarray(packs[stage].params, dtype=np.float64).ravel())
              for stage in ("controller", "sensor", "actuator")]
    parts.append(("smooth", smooth))
    offsets = dict(zip([k for k, _ in parts],
                       np.cumsum([0] + [a.size for _, a in parts[:-1]]).tolist(), strict=True))
    offsets["smooth"] = offsets["smooth"] if smooth.size else -1
    fp = np.ascontiguousarray(np.concatenate([a for _, a in parts]), dtype=np.float64)
    return fp, offsets, sig.size // TERM_COLS


def _scratch_offsets(n: int, plant_mod: ModuleType, packs: dict[str, Packed]) -> dict[str, int]:
    """w: ddq_ref (n), the measurement (4 n), the plant's derivative and kind scratch,
    then the controller's, sensor's and actuator's: the offset of each, and the end."""
    out = {"meas": n, "plant": 5 * n}
    plant_work = plant_dispatch.deriv_work(n) + plant_mod.work_size(n)
    out["controller"] = out["plant"] + plant_work
    out["sensor"] = out["controller"] + packs["controller"].work
    out["actuator"] = out["sensor"] + packs["sensor"].work
    out["end"] = out["actuator"] + packs["actuator"].work
    return out


def _int_table(rows: list[tuple]) -> tuple[list[int], dict[str, int]]:
    """The header (zeros, set by the caller) and each block's row with its extra ints;
    rows are (stage, code, xo, xn, yo, yn, po, pnum, wo, wn, extra). Returns the ints
    and each stage's base."""
    it_list = [0] * IT_HEADER
    bases = {}
    for stage, code, xo, xn, yo, yn, po, pnum, wo, wn, extra in rows:
        bases[stage] = len(it_list)
        row = [0] * BLOCK_ROW
        row[B_KIND], row[B_XO], row[B_XN], row[B_YO], row[B_YN] = code, xo, xn, yo, yn
        row[B_PO], row[B_PN], row[B_WO], row[B_WN] = po, pnum, wo, wn
        assert len(row) == B_EXTRA
        it_list += row + [int(v) for v in extra]
    return it_list, bases


def build(spec: Experiment) -> Problem:
    """Turn a validated spec into the kernel tables, names and the initial state."""
    plant = spec.plant
    n = plant.n_joints
    x0_plant = _plant_x0(plant, n)
    act_kind, sensor_kind, sampled = _stage_kinds(spec)
    kinds = {"plant": plant.kind, "sensor": sensor_kind, "controller": spec.controller.kind,
             "actuator": act_kind}
    registries = {"plant": registry.PLANTS, "sensor": registry.SENSORS,
                  "controller": registry.CONTROLLERS, "actuator": registry.ACTUATORS}
    modules = {stage: registries[stage].module(kinds[stage]) for stage in kinds}
    plant_mod = modules["plant"]

    p_nominal = plant_mod.pack(plant, n, actual=False)
    p_actual = (plant_mod.pack(plant, n, actual=True) if plant.actual is not None
                else p_nominal.copy())
    _check_plant(plant_mod, p_nominal, p_actual, n)
    packs = _pack_stages(spec, n, x0_plant, modules, sampled)
    fp, po, nsig = _float_table(spec, n, p_nominal, p_actual, packs)
    ctrl_p = packs["controller"]

    # states: plant then controller (then the held values); signals: common then controller
    state_names = _state_names(spec, n, ctrl_p.states, sampled)
    ctrl_xo = len(PLANT_STATES) * n
    signal_names = [s for base in COMMON_SIGNALS for s in joint_names(base, n)]
    ctrl_yo = len(signal_names)
    signal_names += [f"{spec.controller.kind}.{s}" for s in ctrl_p.signals]
    x0 = np.concatenate([x0_plant, np.asarray(ctrl_p.x0, dtype=np.float64)]).astype(np.float64)
    x_hold = ctrl_xo + len(ctrl_p.states)
    if sampled:  # the held values: states of rate 0, set by the per-sample update
        x0 = np.concatenate([x0, np.zeros(HOLD_ROWS * n + 1)])

    wo = _scratch_offsets(n, plant_mod, packs)
    deriv_work = plant_dispatch.deriv_work(n)  # the derivative's scratch, then the kind's
    plant_packed = Packed(params=p_nominal, ints=[po["actual"], wo["plant"] + deriv_work],
                          states=state_names[:ctrl_xo], work=deriv_work)
    rows = [("plant", registries["plant"].code(plant.kind), 0, 4 * n, 0, 0, po["nominal"],
             p_nominal.size, wo["plant"], wo["controller"] - wo["plant"],
             _row_ints(flexible, plant_packed, n, (po["nominal"], 0, 0, wo["plant"])))]
    for stage in ("sensor", "controller", "actuator"):
        p = packs[stage]
        xo, xn, yo, yn = ((ctrl_xo, len(p.states), ctrl_yo, len(p.signals))
                          if stage == "controller" else (0, 0, 0, 0))
        rows.append((stage, registries[stage].code(kinds[stage]), xo, xn, yo, yn, po[stage],
                     np.asarray(p.params).size, wo[stage], p.work,
                     _row_ints(modules[stage], p, n, (po[stage], xo, yo, wo[stage]))))
    it_list, bases = _int_table(rows)
    it = np.array(it_list, dtype=np.int64)
    header = {IT_N: n, IT_NX: x0.size, IT_NY: len(signal_names), IT_NW: wo["end"],
              IT_SIG: po["sig"], IT_NSIG: nsig, IT_WMEAS: wo["meas"],
              IT_PLANT: bases["plant"], IT_SENSOR: bases["sensor"],
              IT_CTRL: bases["controller"], IT_ACT: bases["actuator"],
              IT_SAMPLED: 0 if not sampled else (
                  SAMPLED_EULER if spec.implementation.discretization == "euler"
                  else SAMPLED_EXACT),
              IT_XHOLD: x_hold, IT_SMOOTH: po["smooth"]}
    for slot, value in header.items():
        it[slot] = value
    packed = {"plant": plant_packed, **packs}
    blocks = {stage: Block(stage, kinds[stage], modules[stage], bases[stage], packed[stage],
                           po["nominal" if stage == "plant" else stage]) for stage in kinds}
    groups = [] if sampled else [(ctrl_xo + first, count, stride, wo["controller"] + coef)
                                 for first, count, stride, coef in ctrl_p.rank_one]
    problem = Problem(spec=spec, it=it, fp=fp, state_names=state_names,
                      signal_names=tuple(signal_names), x0=x0,
                      atol=atol_vector(spec, state_names), blocks=blocks,
                      jac_groups=np.array(groups, dtype=np.int64).reshape(-1, 4))
    problem.bind()
    _init_states(problem)
    return problem


def _row_ints(module, packed: Packed, n: int, bases: tuple[int, int, int, int]) -> list[int]:
    """A block's extra ints: its module's own (``packed.ints``), then, where the module
    declares a ``LAYOUT`` (fjrun.blocks.fields), the absolute offset of each of its
    fields, from the area bases (params, states, signals, scratch) the builder chose.
    A module whose packed sizes disagree with its layout is refused here."""
    layout = getattr(module, "LAYOUT", None)
    own = [int(v) for v in packed.ints]
    if layout is None:
        return own
    from fjrun.blocks.fields import AREAS

    where = f"block {module.__name__}"
    if len(own) != len(layout.ints):
        raise RuntimeError(f"{where}: packs {len(own)} ints, its layout declares "
                           f"{len(layout.ints)} ({', '.join(layout.ints)})")
    dims = {"n": n, **packed.dims}
    layout.check(where, {"params": np.asarray(packed.params).size,
                         "states": len(packed.states), "signals": len(packed.signals),
                         "scratch": packed.work}, **dims)
    return own + layout.slot_ints(dict(zip(AREAS, bases, strict=True)), **dims)


def _init_states(problem: Problem) -> None:
    """Every DSC filter starts at its input: x_if(0) = x_id(0), set in chain order
    (the controller module's FILTER_CHAIN), then the module's own init_state.

    Each filter input depends only on the filters before it, so evaluating the
    signals after setting each filter gives exactly the sequential definition.
    """
    spec = problem.spec
    mod = problem.blocks["controller"].module
    chain = list(getattr(mod, "FILTER_CHAIN", ()))
    hook = getattr(mod, "init_state", None)
    if getattr(spec.controller, "filter_init", "input") == "zero":
        chain = []
    if not chain and hook is None:
        return
    from fjrun.blocks.loop import closed_loop

    n = problem.n
    x = problem.x0
    dx = np.empty_like(x)
    y = np.empty(len(problem.signal_names))
    w = np.empty(int(problem.it[IT_NW]))
    t0 = 0.0
    kind = spec.controller.kind
    it = problem.it
    if it[IT_SAMPLED] != 0:
        # a sampled loop's held values do not exist before its first sample: the
        # initial states come from the continuous loop (ideal sensor, saturation;
        # the held actuator's parameters start with the limits, as saturation's)
        from fjrun.blocks.abi import bind_block

        it = it.copy()
        it[IT_SAMPLED] = 0
        it[it[IT_SENSOR] + B_KIND] = registry.SENSORS.code("ideal")
        it[it[IT_ACT] + B_KIND] = registry.ACTUATORS.code("saturation")
        bind_block(it, int(it[IT_SENSOR]), "sensor", registry.SENSORS.module("ideal"))
        bind_block(it, int(it[IT_ACT]), "actuator", registry.ACTUATORS.module("saturation"))

    def evaluate(state):
        closed_loop(t0, state, dx, y, w, it, problem.fp)
        return y

    for state, signal in chain:
        for i in range(1, n + 1):
            evaluate(x)
            x[problem.state_index(f"{kind}.{state}_{i}")] = y[
                problem.signal_index(f"{kind}.{signal}_{i}")]
    if hook is not None:
        hook(x, evaluate, problem.state_index, problem.signal_index, n)
