"""Serial or tree arms from a URDF, read with Pinocchio, packed as a kinematic tree.

``urdf`` is a robot name from the ``example-robot-data`` package (panda, ur5,
double_pendulum, ...; the URDFs ship under ``cmeel.prefix/share/example-robot-data/
robots/`` in site-packages) or a path to a ``.urdf`` file. The joints not listed in
``joints`` are locked at their neutral position (``pin.buildReducedModel``, which
merges the locked bodies into their parents); gravity acts along -z of the base.
Pinocchio is imported here only (optional extra ``fjrun[robots]``).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from fjrun.dynamics.tree import pack_tree

__all__ = [
    "INSTALL_HINT", "RobotsMissing", "joint_limits", "load_model", "pack_model", "pack_urdf",
    "revolute_joints", "robot_urdf",
]

INSTALL_HINT = "plant.urdf needs Pinocchio and example-robot-data: pip install 'fjrun[robots]'"

# robot name -> URDF inside example-robot-data's robots/ folder (others: <name>_description/urdf/<name>.urdf)
_KNOWN = {
    "panda": "panda_description/urdf/panda.urdf",
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
}

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


class RobotsMissing(ImportError):
    """Pinocchio or example-robot-data is not installed."""


def _pin():
    try:
        import pinocchio as pin
    except ImportError as exc:
        raise RobotsMissing(INSTALL_HINT) from exc
    return pin


def _robots_folder() -> Path:
    """example-robot-data's robots/ folder (the wheel has no Python loader)."""
    import site
    import sys

    roots = [Path(p) for p in sys.path if p] + [Path(p) for p in site.getsitepackages()]
    spec = importlib.util.find_spec("pinocchio")
    if spec is not None and spec.origin is not None:
        roots += list(Path(spec.origin).parents)
    for root in roots:
        for cand in (root / "cmeel.prefix/share/example-robot-data/robots",
                     root / "share/example-robot-data/robots"):
            if cand.is_dir():
                return cand
    raise RobotsMissing(INSTALL_HINT)


def robot_urdf(urdf: str | Path) -> Path:
    """Path of a URDF given as a file path or an example-robot-data robot name."""
    p = Path(urdf)
    if p.suffix.lower() == ".urdf" or p.is_file():
        if not p.is_file():
            raise ValueError(f"plant.urdf: file {str(p)!r} not found")
        return p
    folder = _robots_folder()
    rel = _KNOWN.get(str(urdf), f"{urdf}_description/urdf/{urdf}.urdf")
    path = folder / rel
    if not path.is_file():
        names = sorted(_KNOWN)
        raise ValueError(f"plant.urdf: no robot {str(urdf)!r} in example-robot-data (known: "
                         f"{', '.join(names)}; or give a path to a .urdf file)")
    return path


def revolute_joints(model) -> list[str]:
    """Names of the model's one-degree-of-freedom revolute joints, in tree order."""
    out = []
    for j in range(1, model.njoints):
        short = model.joints[j].shortname()
        if short.startswith("JointModelR") and not short.startswith("JointModelRUB") \
                and model.joints[j].nq == 1:
            out.append(model.names[j])
    return out


def load_model(urdf: str | Path, joints: list[str] | None = None):
    """Pinocchio model of the URDF with only ``joints`` free (default: every revolute joint)."""
    pin = _pin()
    path = robot_urdf(urdf)
    model = pin.buildModelFromUrdf(str(path))
    if joints is None:
        joints = revolute_joints(model)
    names = list(model.names)
    for name in joints:
        if name not in names:
            raise ValueError(f"plant.joints: no joint {name!r} in {path.name} "
                             f"(revolute joints: {', '.join(revolute_joints(model))})")
    if len(set(joints)) != len(joints):
        raise ValueError("plant.joints: a joint is listed twice")
    lock = [model.getJointId(nm) for nm in names[1:] if nm not in joints]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    return model


def pack_urdf(urdf: str | Path, joints: list[str] | None = None, g: float = 9.81,
              armature: bool = True):
    """(packed tree parameters, joint names) of a URDF arm; gravity (0, 0, -g) in the base frame.

    armature: include the model's rotor inertias (URDF usually gives none: zeros).
    """
    model = load_model(urdf, joints)
    return pack_model(model, g, armature), [model.names[j] for j in range(1, model.njoints)]


def joint_limits(urdf: str | Path, joints: list[str] | None = None) -> dict[str, np.ndarray]:
    """Per free joint: ``damping`` (the URDF's <dynamics damping> [N m s/rad]),
    ``effort`` [N m], ``velocity`` [rad/s], ``lower`` and ``upper`` [rad] (<limit>).
    A limit the URDF does not give (0 effort or velocity, an empty position range,
    Pinocchio's numeric-max placeholders) reads as inf (-inf for lower)."""
    model = load_model(urdf, joints)
    big = 1e10

    def limit(v):
        v = np.array(v, dtype=np.float64)
        return np.where(~np.isfinite(v) | (v <= 0) | (v >= big), np.inf, v)

    lo = np.array(model.lowerPositionLimit, dtype=np.float64)
    hi = np.array(model.upperPositionLimit, dtype=np.float64)
    none = ~(np.isfinite(lo) & np.isfinite(hi)) | (hi <= lo) | (np.abs(lo) >= big) \
        | (np.abs(hi) >= big)
    return {
        "damping": np.array(model.damping, dtype=np.float64),
        "effort": limit(model.effortLimit),
        "velocity": limit(model.velocityLimit),
        "lower": np.where(none, -np.inf, lo),
        "upper": np.where(none, np.inf, hi),
    }


def pack_model(model, g: float = 9.81, armature: bool = True) -> np.ndarray:
    """Packed tree parameters of a Pinocchio model whose joints are all 1-dof revolute."""
    n = model.njoints - 1
    if model.nq != n or model.nv != n:
        raise ValueError(f"plant.joints: the free joints must be 1-dof revolute joints "
                         f"(nq = {model.nq}, nv = {model.nv} for {n} joints)")
    parent, rot, pos, axis, mass, com, inertia = [], [], [], [], [], [], []
    for j in range(1, n + 1):
        jm = model.joints[j]
        short = jm.shortname()
        if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            ax = _AXES[short[-1]]
        elif short == "JointModelRevoluteUnaligned":
            ax = tuple(np.asarray(jm.extract().axis, dtype=np.float64))
        else:
            raise ValueError(f"plant.joints: joint {model.names[j]!r} is {short}, "
                             "only revolute joints are supported")
        parent.append(model.parents[j] - 1)
        M = model.jointPlacements[j]
        rot.append(np.array(M.rotation))
        pos.append(np.array(M.translation))
        axis.append(ax)
        Y = model.inertias[j]
        mass.append(float(Y.mass))
        com.append(np.array(Y.lever))
        inertia.append(np.array(Y.inertia))
    arm = np.array(model.armature, dtype=np.float64) if armature else None
    return pack_tree(parent, rot, pos, axis, mass, com, inertia, (0.0, 0.0, -float(g)), arm)
