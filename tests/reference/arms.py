"""Pinocchio models of the arms, built from their conventions, not from fjrun's packing."""

from __future__ import annotations

import numpy as np


def planar_model(m, l, lc, I, g=9.81):
    """Planar n-link arm: joints about z, q = 0 hangs along -y, gravity -y (issue 11 convention)."""
    import pinocchio as pin

    model = pin.Model()
    parent = 0
    for i in range(len(m)):
        offset = np.zeros(3) if i == 0 else np.array([0.0, -l[i - 1], 0.0])
        jid = model.addJoint(parent, pin.JointModelRZ(), pin.SE3(np.eye(3), offset), f"joint{i + 1}")
        inertia = pin.Inertia(float(m[i]), np.array([0.0, -lc[i], 0.0]), np.eye(3) * I[i])
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        parent = jid
    model.gravity = pin.Motion(np.array([0.0, -g, 0.0]), np.zeros(3))
    return model


def panda_model(g=9.81):
    """The Panda's seven arm joints, fingers locked at neutral, gravity -z (read independently)."""
    import pinocchio as pin

    from fjrun.dynamics.urdf import robot_urdf

    full = pin.buildModelFromUrdf(str(robot_urdf("panda")))
    lock = [full.getJointId(n) for n in full.names[1:] if "finger" in n]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    model.gravity = pin.Motion(np.array([0.0, 0.0, -g]), np.zeros(3))
    return model


def pin_terms(model, q, v):
    """(D, C v, G) from Pinocchio's crba, nonLinearEffects - G, computeGeneralizedGravity."""
    import pinocchio as pin

    data = model.createData()
    D = pin.crba(model, data, q).copy()
    D = np.triu(D) + np.triu(D, 1).T  # crba fills the upper triangle
    G = pin.computeGeneralizedGravity(model, data, q).copy()
    nle = pin.nonLinearEffects(model, data, q, v).copy()
    rnea0 = pin.rnea(model, data, q, v, np.zeros(model.nv)).copy()
    return D, nle - G, G, rnea0
