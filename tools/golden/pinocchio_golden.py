#!/usr/bin/env python3
"""Golden values of the URDF arms' kinematics and dynamics, computed by Pinocchio.

The Rust tests in model/tests/pinocchio_golden.rs compare tdyn-model's URDF arm against the
JSON files this script writes, so CI never needs Pinocchio. See README.md beside this file.

For each arm: build the Pinocchio model from the URDF, lock every joint that is not on the
chain from the base link to the tool link at position 0 (buildReducedModel), add the tool
frame, then at 50 seeded random states (q uniform within the limits, [-pi, pi] where a joint
has none; qd uniform in [-2, 2]) record:

  mass        M(q)                               crba, symmetrized
  nle         C(q, qd) qd + g(q)                 nonLinearEffects
  gravity     g(q)                               computeGeneralizedGravity
  jacobian    6 x n frame Jacobian, LOCAL_WORLD_ALIGNED (linear rows first)
  jdot_qd     classical acceleration of the tool frame origin at qdd = 0,
              LOCAL_WORLD_ALIGNED (linear, then angular)
  tool_position, tool_rotation   oMf of the tool frame (world_from_tool)

Joint values are given as angles / displacements in chain order (a continuous joint's angle,
not Pinocchio's (cos, sin) pair).
"""

import argparse
import json
import math
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

REPO = pathlib.Path(__file__).resolve().parents[2]

# name, URDF (relative to the repository), base link, tool link
ARMS = [
    ("panda", "models/panda/panda.urdf", "panda_link0", "panda_hand_tcp"),
    ("ur5", "models/ur5/ur5_robot.urdf", "base_link", "tool0"),
    ("paper_two_link", "models/paper_two_link/two_link.urdf", "base", "tip"),
    ("mixed_chain", "model/tests/data/mixed_chain.urdf", "base", "tool"),
]

SAMPLES = 50
SEED = 20240611
QD_MAX = 2.0


def chain_joint_names(urdf_path, base_link, tool_link):
    """Names of the moving joints from base to tool, read from the URDF itself."""
    root = ET.parse(urdf_path).getroot()
    parent_joint = {}
    for joint in root.findall("joint"):
        parent_joint[joint.find("child").get("link")] = (
            joint.get("name"),
            joint.get("type"),
            joint.find("parent").get("link"),
        )
    names = []
    link = tool_link
    while link != base_link:
        name, kind, parent = parent_joint[link]
        if kind != "fixed":
            names.append(name)
        link = parent
    return list(reversed(names))


def q_of_angles(model, angles):
    """Pinocchio configuration from one value per joint (continuous joints use cos, sin)."""
    q = np.zeros(model.nq)
    for jid in range(1, model.njoints):
        j = model.joints[jid]
        a = angles[j.idx_v]
        if j.nq == 2:
            q[j.idx_q] = math.cos(a)
            q[j.idx_q + 1] = math.sin(a)
        else:
            q[j.idx_q] = a
    return q


def golden(name, urdf_rel, base_link, tool_link, rng):
    urdf_path = str(REPO / urdf_rel)
    full = pin.buildModelFromUrdf(urdf_path)
    chain = chain_joint_names(urdf_path, base_link, tool_link)
    lock = [
        full.getJointId(full.names[jid])
        for jid in range(1, full.njoints)
        if full.names[jid] not in chain
    ]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    names = [model.names[jid] for jid in range(1, model.njoints)]
    assert names == chain, (names, chain)
    data = model.createData()
    fid = model.getFrameId(tool_link)
    base_fid = model.getFrameId(base_link)
    n = model.nv

    lower = np.zeros(n)
    upper = np.zeros(n)
    for jid in range(1, model.njoints):
        j = model.joints[jid]
        if j.nq == 2:
            lo, hi = -math.pi, math.pi
        else:
            lo = model.lowerPositionLimit[j.idx_q]
            hi = model.upperPositionLimit[j.idx_q]
            if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
                lo, hi = -math.pi, math.pi
        lower[j.idx_v] = lo
        upper[j.idx_v] = hi

    samples = []
    for _ in range(SAMPLES):
        angles = rng.uniform(lower, upper)
        qd = rng.uniform(-QD_MAX, QD_MAX, n)
        q = q_of_angles(model, angles)

        mass = pin.crba(model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        nle = pin.nonLinearEffects(model, data, q, qd)
        grav = pin.computeGeneralizedGravity(model, data, q)

        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        jac = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)

        pin.forwardKinematics(model, data, q, qd, np.zeros(n))
        pin.updateFramePlacements(model, data)
        acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        pose = data.oMf[fid]

        samples.append(
            {
                "q": angles.tolist(),
                "qd": qd.tolist(),
                "mass": mass.tolist(),
                "nle": nle.tolist(),
                "gravity": grav.tolist(),
                "jacobian": jac.tolist(),
                "jdot_qd": np.concatenate([acc.linear, acc.angular]).tolist(),
                "tool_position": pose.translation.tolist(),
                "tool_rotation": pose.rotation.tolist(),
            }
        )

    base_pose = data.oMf[base_fid]
    return {
        "arm": name,
        "urdf": urdf_rel,
        "base_link": base_link,
        "tool_link": tool_link,
        "generator": f"tools/golden/pinocchio_golden.py, pinocchio {pin.__version__}",
        "seed": SEED,
        "gravity_mps2": model.gravity.linear.tolist(),
        "world_from_base_position": base_pose.translation.tolist(),
        "joint_names": names,
        "locked_joints": [full.names[jid] for jid in lock],
        "samples": samples,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        default=str(REPO / "model" / "tests" / "golden"),
        help="folder for the <arm>.json files",
    )
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i, (name, urdf, base, tool) in enumerate(ARMS):
        rng = np.random.default_rng(SEED + i)
        result = golden(name, urdf, base, tool, rng)
        path = out / f"{name}.json"
        path.write_text(json.dumps(result, indent=None, separators=(",", ":")) + "\n")
        print(f"{path}: {len(result['samples'])} samples, {len(result['joint_names'])} joints")


if __name__ == "__main__":
    main()
