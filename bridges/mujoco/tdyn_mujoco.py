#!/usr/bin/env python3
"""tdyn_mujoco: a tdyn plant in which MuJoCo integrates the arm.

MuJoCo (PyPI ``mujoco``) integrates the arm of an MJCF or URDF model with RK4 at the
scenario's substep rate; the process serves it to the unmodified tdyn controller through
the bridge endpoint of ``bridges/python/tdyn_bridge.py`` (the C ABI of tdyn-bridge-c), so it
has plant-sim's guarantees: one bound controller, the plant's own limits, brakes until the
first command, hold, safe torque.

The environment, from the scenario's ``[plant.environment]``:

- ``--contact bridge`` (default): the paper's stiff unilateral surface, ``f_z = K_E (z -
  z_s(y)) + C_E zd`` while the tool point is below ``z_s(y)`` for ``y_min <= y <= y_max``,
  never pulling, frictionless (``f_y = 0``). The bridge applies ``-J^T f`` inside every
  MuJoCo force evaluation (``mjcb_passive``, so also at every RK4 stage), exactly as
  plant-sim integrates its contact.
- ``--contact mujoco``: MuJoCo's own contact: a sphere of ``--tip-radius`` at the tool
  point against a plane kept tangent to ``z_s(y)`` under it, frictionless (condim 1), its
  soft-constraint stiffness set so that the contact pushes back as the scenario's ``K_E``
  would (impedance at its minimum, the direct ``solref`` scaled by MuJoCo's own constraint
  inertia); ``--solref 0.02,1`` takes MuJoCo's default soft contact instead.

A scenario whose ``[plant.arm]`` names a ``urdf`` (the Franka Panda of
``deploy/scenarios/panda_press.toml``) runs that arm as plant-sim does (SPEC section 6): the
chain from ``base_link`` to ``tool_link`` (every other joint locked at 0, the URDF's
``<dynamics>`` ignored as tdyn-model ignores it; ``armature_kgm2``, ``friction_nms_per_rad``,
``mass_scale``, ``gravity_mps2``, the base mount from the table), no joint limits, the start
pose ``[plant] start_q_rad``, and the stiff frictionless plane of ``[plant.table]``, applied by
the bridge at every RK4 stage (``lambda = K delta - C n . v >= 0`` along its normal ``n``). Its
force sensor has 6 components: the force and the moment (zero: a point contact at the tool
point) about the tool point, world axes.

The sensed force is published with the project's convention: the force the tool exerts ON
the environment, world axes (pressing down gives ``f_z < 0``).

Run (after ``cargo build --release``)::

    python3 bridges/mujoco/tdyn_mujoco.py --prefix robot1 --clock lockstep &
    target/release/controller --prefix robot1 --record /tmp/r.bin

    S=deploy/scenarios/panda_press.toml
    python3 bridges/mujoco/tdyn_mujoco.py --scenario $S --prefix robot1 --clock lockstep &
    target/release/controller --scenario $S --prefix robot1 --record /tmp/r.bin
"""

import argparse
import ctypes
import gc
import json
import math
import os
import pathlib
import resource
import signal
import sys
import time
import tomllib
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "bridges" / "python"))
import tdyn_bridge  # noqa: E402


class Environment:
    """The paper's environment (SPEC section 2) from ``[plant.environment]``."""

    def __init__(self, table):
        self.y_min = table["y_min_m"]
        self.y_max = table["y_max_m"]
        self.k = table["stiffness_n_per_m"]
        self.c = table["damping_ns_per_m"]
        if table.get("mass_kg", 0.0) != 0.0:
            raise SystemExit(
                "tdyn_mujoco: [plant.environment] mass_kg must be 0: this bridge models a "
                "massless environment (the paper's M_E = 0)"
            )
        s = table["surface"]
        self.base = s["base_z_m"]
        self.start = s["step_start_y_m"]
        self.end = s["step_end_y_m"]
        self.depth = s["step_depth_m"]
        # Highest point of the surface: above it the tool is in free space.
        self.z_top = max(self.base, self.base - self.depth)

    def height(self, y):
        """Surface height z_s(y) [m] (the same formula as tdyn-model's surface)."""
        if y < self.start:
            return self.base
        if y > self.end:
            return self.base - self.depth
        mid = 0.5 * (self.start + self.end)
        return self.base - 0.5 * self.depth * (1.0 + math.sin(math.pi * (y - mid) / (self.end - self.start)))

    def slope(self, y):
        """dz_s/dy [m/m]."""
        if y < self.start or y > self.end:
            return 0.0
        w = self.end - self.start
        mid = 0.5 * (self.start + self.end)
        return -0.5 * self.depth * math.cos(math.pi * (y - mid) / w) * math.pi / w

    def force_z(self, y, z, zd):
        """Force of the tool on the environment along z [N] (<= 0; 0 off the surface)."""
        if not (self.y_min <= y <= self.y_max):
            return 0.0
        pen = z - self.height(y)
        if pen >= 0.0:
            return 0.0
        f = self.c * zd + self.k * pen
        return f if f < 0.0 else 0.0

    def free(self, p):
        """Whether the point ``p`` is certainly off the surface (above it, or beside it)."""
        return p[2] >= self.z_top or not (self.y_min <= p[1] <= self.y_max)

    def force(self, p, v):
        """The tool's force on the environment [N] (world axes) at ``p`` moving at ``v``."""
        return (0.0, 0.0, self.force_z(p[1], p[2], v[2]))

    @property
    def needs_speed(self):
        return self.c != 0.0


class Plane:
    """plant-sim's stiff, frictionless plane of a URDF arm (``[plant.table]``, SPEC section 6):
    ``n . x = height_m``, ``n`` out of the plane into free space. With the tool point's depth
    ``delta = height - n . p > 0`` the plane pushes along ``n`` with ``lambda = K delta + C
    delta_rate`` (``delta_rate = -n . v``), never pulling (``lambda >= 0``); the tool's force on
    the plane is ``-lambda n`` and its moment about the tool point is zero (a point contact
    there), so pressing down on a table gives ``f_z < 0``."""

    def __init__(self, table):
        if table.get("profile") is not None:
            raise SystemExit(
                "tdyn_mujoco: [plant.table] profile is not supported by this bridge (a flat plane "
                "only); drop [plant.table.profile] or run plant-sim"
            )
        n = np.array(table["normal"], dtype=float)
        norm = float(np.linalg.norm(n))
        if not norm > 1e-9:
            raise SystemExit(f"tdyn_mujoco: [plant.table] normal is {table['normal']}, a zero vector; give a direction")
        self.n = [float(c) for c in n / norm]
        self.height = float(table["height_m"])
        self.k = float(table["stiffness_n_per_m"])
        self.c = float(table.get("damping_ns_per_m", 0.0))
        if self.k < 0.0 or self.c < 0.0:
            raise SystemExit("tdyn_mujoco: [plant.table] stiffness_n_per_m and damping_ns_per_m must be >= 0")

    def free(self, p):
        """Whether the point ``p`` is above the plane (no force, whatever its speed)."""
        n = self.n
        return self.height - (n[0] * p[0] + n[1] * p[1] + n[2] * p[2]) <= 0.0

    def force(self, p, v):
        """The tool's force on the plane [N] (world axes) at point ``p`` moving at ``v``."""
        n = self.n
        depth = self.height - (n[0] * p[0] + n[1] * p[1] + n[2] * p[2])
        if depth <= 0.0:
            return (0.0, 0.0, 0.0)
        lam = self.k * depth - self.c * (n[0] * v[0] + n[1] * v[1] + n[2] * v[2])
        if lam <= 0.0:
            return (0.0, 0.0, 0.0)
        return (-lam * n[0], -lam * n[1], -lam * n[2])

    @property
    def needs_speed(self):
        return self.c != 0.0


def fix_inertias(spec):
    """MuJoCo needs positive principal inertias; a slender rod has none about its axis
    (the paper arm's URDF says iyy = 0). Raise any below 1e-9 kg m^2 to that, about the
    same principal axis: nothing turns about it in a chain of hinges normal to it."""
    for body in spec.bodies:
        if not body.explicitinertial or body.mass <= 0.0:
            continue
        fi = body.fullinertia
        if np.isnan(fi[0]):
            continue
        full = np.array([[fi[0], fi[3], fi[4]], [fi[3], fi[1], fi[5]], [fi[4], fi[5], fi[2]]])
        w, v = np.linalg.eigh(full)
        if w.min() >= 1e-9:
            continue
        full = v @ np.diag(np.maximum(w, 1e-9)) @ v.T
        body.fullinertia = [full[0, 0], full[1, 1], full[2, 2], full[0, 1], full[0, 2], full[1, 2]]


MOVING = ("revolute", "continuous", "prismatic")


def chain_urdf(path, base_link, tool_link):
    """The URDF at ``path`` as tdyn-model's ``UrdfArm`` reads it (model/src/urdf_arm.rs), for
    MuJoCo: the joints on the path from ``base_link`` to ``tool_link`` are the arm's; every
    other joint, of any type, is locked at 0 (made fixed: a gripper's fingers, joints above the
    base), so its links are folded in with their mass; ``<dynamics>`` (damping, friction) is
    dropped, as tdyn ignores it (the scenario's ``friction_nms_per_rad`` is applied instead),
    and so are
    ``<mimic>``, ``<visual>`` and ``<collision>`` (no meshes are needed, and the only contact
    is the bridge's plane). Returns the URDF text and the arm's joint names, base to tool."""
    root = ET.parse(path).getroot()
    links = {l.get("name") for l in root.findall("link")}
    for name, key in ((base_link, "base_link"), (tool_link, "tool_link")):
        if name not in links:
            raise SystemExit(f"tdyn_mujoco: [plant.arm] {key} = {name!r} is not a link of {path} (links: {sorted(links)})")
    parent_joint = {j.find("child").get("link"): j for j in root.findall("joint")}
    path_joints = []
    link = tool_link
    while link != base_link:
        j = parent_joint.get(link)
        if j is None:
            raise SystemExit(f"tdyn_mujoco: [plant.arm] tool_link {tool_link!r} is not below base_link {base_link!r} in {path}")
        path_joints.append(j)
        link = j.find("parent").get("link")
    on_path = {id(j) for j in path_joints}
    for j in root.findall("joint"):
        if j.get("type") != "fixed" and id(j) not in on_path:
            j.set("type", "fixed")
        for tag in ("dynamics", "mimic"):
            for e in j.findall(tag):
                j.remove(e)
    for l in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in l.findall(tag):
                l.remove(e)
    for tag in ("transmission", "gazebo"):
        for e in root.findall(tag):
            root.remove(e)
    names = [j.get("name") for j in reversed(path_joints) if j.get("type") in MOVING]
    return ET.tostring(root, encoding="unicode"), names


def rpy_quat(rpy):
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) as MuJoCo's quaternion (w, x, y, z)."""
    r, p, y = (0.5 * v for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def per_joint(arm, key, names, default):
    """A per-joint array of ``[plant.arm]`` (empty or absent: ``default`` for every joint)."""
    values = arm.get(key, [])
    if not values:
        return [default] * len(names)
    if len(values) != len(names):
        raise SystemExit(f"tdyn_mujoco: [plant.arm] {key} has {len(values)} entries for {len(names)} joints ({', '.join(names)})")
    return [float(v) for v in values]


def urdf_arm_spec(arm, folder, model_path=None):
    """The MjSpec of a scenario's URDF arm (``[plant.arm]`` with ``urdf``), as plant-sim builds
    its truth: the chain's joints, ``armature_kgm2`` on the joints, ``friction_nms_per_rad`` as
    viscous joint damping (``bias += friction qd``), ``mass_scale`` on the mass and inertia of
    what each joint moves, the base mount. Returns (spec, joint names)."""
    path = pathlib.Path(model_path) if model_path else (folder / arm["urdf"])
    text, names = chain_urdf(path, arm["base_link"], arm["tool_link"])
    spec = mujoco.MjSpec.from_string(text)
    armature = per_joint(arm, "armature_kgm2", names, 0.0)
    friction = per_joint(arm, "friction_nms_per_rad", names, 0.0)
    scale = per_joint(arm, "mass_scale", names, 1.0)
    joints = {j.name: j for j in spec.joints}
    for i, name in enumerate(names):
        joints[name].armature = armature[i]
        joints[name].damping = [friction[i], 0.0, 0.0]  # linear (viscous) term only
        joints[name].frictionloss = 0.0
    if any(s != 1.0 for s in scale):
        index = {name: i for i, name in enumerate(names)}
        for body in spec.bodies:
            # The body's mass belongs to the nearest arm joint at or above it.
            b, k = body, None
            while b is not None and k is None:
                k = next((index[j.name] for j in b.joints if j.name in index), None)
                b = b.parent if b.name != "world" else None
            if k is None or scale[k] == 1.0:
                continue
            body.mass *= scale[k]
            if np.isnan(body.fullinertia[0]):
                body.inertia = [v * scale[k] for v in body.inertia]
            else:
                body.fullinertia = [v * scale[k] for v in body.fullinertia]
    xyz, rpy = arm.get("base_xyz_m", [0.0, 0.0, 0.0]), arm.get("base_rpy_rad", [0.0, 0.0, 0.0])
    if any(v != 0.0 for v in list(xyz) + list(rpy)):
        # The URDF root's links hang off the world body: move them all by the mount.
        mount = np.array(rpy_quat(rpy))
        for body in spec.worldbody.bodies:
            pos, quat = np.zeros(3), np.zeros(4)
            mujoco.mju_rotVecQuat(pos, np.array(body.pos, dtype=float), mount)
            mujoco.mju_mulQuat(quat, mount, np.array(body.quat, dtype=float))
            body.pos = pos + np.array(xyz, dtype=float)
            body.quat = quat
    # plant-sim enforces no joint limit (the controller's watchdog watches them).
    for j in spec.joints:
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    return spec, names


def load_model(path, tool, timestep, gravity, surface=None, spec=None):
    """The MJCF or URDF model at ``path`` (or ``spec``, already built) with a site named
    "tool" at the tool point (``tool``: a site, else a body whose origin is the tool point),
    RK4 at ``timestep``, ``gravity`` in world axes [m/s^2]. ``surface``: (environment, sphere
    radius) to add MuJoCo's own contact."""
    if spec is None:
        spec = mujoco.MjSpec.from_file(str(path))
    spec.compiler.fusestatic = False  # keep a URDF's fixed tool link as a body
    fix_inertias(spec)
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.gravity = list(gravity)
    sites = {s.name: s for s in spec.sites}
    bodies = {b.name: b for b in spec.bodies}
    if tool in sites:
        site = sites[tool]
        parent, pos = site.parent, site.pos
    elif tool in bodies:
        parent, pos = bodies[tool], [0.0, 0.0, 0.0]
    else:
        raise SystemExit(
            f"tdyn_mujoco: {path} has no site or body named {tool!r} for the tool point; "
            f"give --tool (sites: {sorted(sites)}, bodies: {sorted(bodies)})"
        )
    parent.add_site(name="tool", pos=pos)
    if surface is not None:
        add_surface(spec, parent, pos, *surface)
    model = spec.compile()
    kinds = {int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)}
    if model.nq != model.nv or any(int(t) not in kinds for t in model.jnt_type):
        raise SystemExit(f"tdyn_mujoco: {path}: every joint must be a hinge or a slide (a fixed base)")
    if model.nv > tdyn_bridge.MAX_DOF:
        raise SystemExit(f"tdyn_mujoco: {path} has {model.nv} joints, tdyn carries at most {tdyn_bridge.MAX_DOF}")
    return model


def add_surface(spec, tool_body, tool_pos, env, radius):
    """MuJoCo's own contact: a frictionless sphere at the tool point against a plane that
    the bridge keeps tangent to z_s(y) under the tool (:meth:`Plant.place_surface`, once a
    period: within 1 ms the tool moves well under a millimetre along y, where the tangent
    plane departs from the profile by nanometres). A height field would do the same with
    MuJoCo's triangles, but it reports one or two contacts by where the sphere sits, which
    doubles the stiffness from one spot to the next."""
    # A mocap body: its pose is the bridge's to set between steps (a world geom's is not).
    frame = spec.worldbody.add_body(name="surface", mocap=True)
    frame.add_geom(name="surface", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.01], condim=1)
    tool_body.add_geom(name="tool_sphere", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0],
                       pos=tool_pos, condim=1, mass=0.0)


def planar_ik(tip, elbow, l1, l2):
    """Joint angles of the planar two-link arm with its tip at ``tip`` = (y, z)."""
    y, z = tip
    c2 = (y * y + z * z - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if abs(c2) > 1.0:
        raise SystemExit(f"tdyn_mujoco: [plant.start] tip_m {tip} is out of the arm's reach")
    q2 = math.acos(max(-1.0, min(1.0, c2)))
    q2 = -q2 if elbow == "up" else q2
    q1 = math.atan2(z, y) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return [q1, q2]


class Plant:
    """The model, its data and the environment: what the bridge reads and steps."""

    def __init__(self, model, env, contact, q0, solref=None, solimp=None):
        self.m = model
        self.d = mujoco.MjData(model)
        self.env = env
        self.contact = contact
        self.site = model.site("tool").id
        self.n = model.nv
        self.jacp = np.zeros((3, self.n))
        self.d.qpos[:] = q0
        self.d.qvel[:] = 0.0
        self.force = np.zeros(6)
        self.push = np.zeros(3)
        self.zero3 = np.zeros(3)
        self.tool_body = int(model.site_bodyid[self.site])
        if env is not None:
            # Bound once: the callback runs at every RK4 stage.
            self.env_free, self.env_force, self.env_speed = env.free, env.force, env.needs_speed
        if contact == "mujoco":
            self.sphere = model.geom("tool_sphere").id
            self.surface = model.geom("surface").id
            self.radius = float(model.geom_size[self.sphere][0])
            self.mocap = int(model.body_mocapid[model.body("surface").id])
            if solref is None:
                self.calibrate(q0)
            else:
                for g in (self.sphere, self.surface):
                    model.geom_solref[g] = solref
                    if solimp is not None:
                        model.geom_solimp[g] = solimp
        mujoco.mj_forward(self.m, self.d)

    def passive(self, m, d):
        """mjcb_passive: the environment pushes back with -f at the tool point (MuJoCo turns
        it into joint forces, J^T (-f)). Runs at every RK4 stage: kept lean, and free space
        costs one test."""
        x = d.site_xpos[self.site]
        p = x.tolist()  # Python floats: cheaper to index than the array
        if self.env_free(p):
            return
        v = (0.0, 0.0, 0.0)
        if self.env_speed:
            mujoco.mj_jacSite(m, d, self.jacp, None, self.site)
            v = (self.jacp @ d.qvel).tolist()
        f = self.env_force(p, v)
        if f[0] or f[1] or f[2]:
            push = self.push
            push[0], push[1], push[2] = -f[0], -f[1], -f[2]
            mujoco.mj_applyFT(m, d, push, self.zero3, x, self.tool_body, d.qfrc_passive)

    def place_surface(self):
        """--contact mujoco: the plane tangent to z_s at the tool's y, lowered by the sphere's
        radius along its normal (so that contact starts when the tool point reaches z_s);
        no contact off the surface's extent."""
        m = self.m
        mujoco.mj_kinematics(m, self.d)
        y = float(self.d.site_xpos[self.site][1])
        on = self.env.y_min <= y <= self.env.y_max
        m.geom_contype[self.surface] = 1 if on else 0
        m.geom_conaffinity[self.surface] = 1 if on else 0
        if not on:
            return
        a = math.atan(self.env.slope(y))
        n = (0.0, -math.sin(a), math.cos(a))  # the normal, turned about +x by a
        z = self.env.height(y)
        d = self.d
        d.mocap_pos[self.mocap] = [-self.radius * n[0], y - self.radius * n[1], z - self.radius * n[2]]
        d.mocap_quat[self.mocap] = [math.cos(0.5 * a), math.sin(0.5 * a), 0.0, 0.0]

    def calibrate(self, q0):
        """Sets MuJoCo's contact so that it pushes back like the scenario's spring: with the
        impedance d at its minimum the normal force is -(stiffness / A) r - (damping / A) v,
        A being MuJoCo's approximate constraint inverse inertia (efc_diagApprox); so
        stiffness = K_E A, damping = C_E A."""
        m, d = self.m, self.d
        mujoco.mju_zero(d.qvel)
        d.qpos[:] = q0
        # Sink the tool point into the surface to make the contact and read its A.
        for _ in range(50):
            self.place_surface()
            mujoco.mj_forward(m, d)
            if d.ncon:
                break
            mujoco.mj_jacSite(m, d, self.jacp, None, self.site)
            dq = np.linalg.lstsq(self.jacp[1:3], np.array([0.0, -0.0001]), rcond=None)[0]
            d.qpos[:] += dq
        if not d.ncon:
            raise SystemExit("tdyn_mujoco: --contact mujoco: the tool never touched the surface near the start pose")
        row = d.contact[0].efc_address
        # The solver's regularizer R = (1 - d) / d * A gives its A at whatever d is in use.
        imp = float(d.efc_KBIP[row][2])
        a = float(d.efc_R[row]) * imp / (1.0 - imp)
        d_min = mujoco.mjMINIMP
        # f = -(stiffness / ((1 - d) A)) r once R dominates A (d tiny): solve for stiffness.
        scale = (1.0 - d_min) * a
        for g in (self.sphere, self.surface):
            m.geom_solref[g] = [-self.env.k * scale, -max(self.env.c, 0.0) * scale]
            m.geom_solimp[g] = [d_min, d_min, 0.001, 0.5, 2.0]
        d.qpos[:] = q0
        mujoco.mju_zero(d.qvel)

    def reading(self):
        """q, qd, the sensed force (world axes, the tool on the environment; its moment
        about the tool point is zero, a point contact there), in contact."""
        m, d = self.m, self.d
        if self.contact == "mujoco":
            self.place_surface()
        mujoco.mj_forward(m, d)
        x = d.site_xpos[self.site]
        if self.env is None:
            f = (0.0, 0.0, 0.0)
        elif self.contact == "bridge":
            mujoco.mj_jacSite(m, d, self.jacp, None, self.site)
            f = self.env.force(x.tolist(), (self.jacp @ d.qvel).tolist())
        else:
            total = np.zeros(3)
            for i in range(d.ncon):
                c = d.contact[i]
                if self.sphere not in (c.geom1, c.geom2):
                    continue
                mujoco.mj_contactForce(m, d, i, self.force)
                # The contact frame's rows are world axes; its force acts on geom2 from
                # geom1. The tool's force on the surface is the one on the surface geom.
                world = c.frame.reshape(3, 3).T @ self.force[:3]
                total += world if c.geom2 == self.surface else -world
            f = tuple(float(v) for v in total)
        return list(d.qpos), list(d.qvel), f, f != (0.0, 0.0, 0.0)

    def step(self, tau, substeps):
        """One period under a constant torque."""
        if self.contact == "mujoco":
            self.place_surface()
        self.d.qfrc_applied[:] = tau[: self.n]
        for _ in range(substeps):
            mujoco.mj_step(self.m, self.d)

    def brake(self, period_s):
        """One period on the brakes: the arm holds its pose, no torque."""
        mujoco.mju_zero(self.d.qvel)
        self.d.time += period_s


def realtime_setup(priority=81):
    """What plant-sim takes by default in real time: SCHED_FIFO one above the controller
    (the plant stands for the drives, whose cycle an overrunning controller must never
    delay) and locked memory. Without the rights: one warning each, and on."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as e:
        print(f"tdyn_mujoco: warning: no SCHED_FIFO {priority} ({e}; need CAP_SYS_NICE or an "
              "rtprio limit): running on the normal scheduler", file=sys.stderr)
    # Only where all memory may be locked (root, taken here for CAP_IPC_LOCK, or no limit):
    # under a finite limit, MCL_FUTURE would make later allocations fail.
    if os.geteuid() != 0 and resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] != resource.RLIM_INFINITY:
        print("tdyn_mujoco: warning: memory not locked (RLIMIT_MEMLOCK is finite)", file=sys.stderr)
        return
    libc = ctypes.CDLL(None, use_errno=True)
    MCL_CURRENT, MCL_FUTURE = 1, 2
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        print(f"tdyn_mujoco: warning: cannot lock memory ({os.strerror(ctypes.get_errno())}; "
              "need CAP_IPC_LOCK or a memlock limit)", file=sys.stderr)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(REPO / "deploy" / "scenarios" / "paper.toml"),
                    help="scenario file; its [plant] table gives rates, start, environment, limits")
    ap.add_argument("--model", default=None,
                    help="MJCF or URDF of the arm (default: a URDF arm's [plant.arm] urdf, else the "
                         "paper arm's paper_arm.xml)")
    ap.add_argument("--tool", default=None,
                    help='site or body of the tool point (default: "tip")')
    ap.add_argument("--q0", default=None,
                    help="start joint angles, comma-separated [rad] (default: [plant] start_q_rad of a "
                         "URDF arm, else [plant.start] by planar IK)")
    ap.add_argument("--contact", choices=["bridge", "mujoco"], default="bridge")
    ap.add_argument("--tip-radius", type=float, default=0.005, help="--contact mujoco: sphere radius [m]")
    ap.add_argument("--solref", default=None,
                    help="--contact mujoco: MuJoCo's solref (e.g. 0.02,1, its default) instead of the "
                         "stiffness calibrated to the scenario's K_E")
    ap.add_argument("--solimp", default=None,
                    help="--contact mujoco with --solref: MuJoCo's solimp (default 0.9,0.95,0.001,0.5,2)")
    ap.add_argument("--clock", choices=["realtime", "lockstep"], default=None,
                    help="default: [plant] clock")
    ap.add_argument("--prefix", default=None, help="service prefix (default $TDYN_PREFIX or tdyn)")
    ap.add_argument("--cycles", type=int, default=0, help="stop after this many periods (0: until stopped)")
    ap.add_argument("--until-released", action="store_true",
                    help="exit when the controller's final command released the arm")
    ap.add_argument("--summary", default=None, help="write the bridge's counts here (JSON)")
    ap.add_argument("--lib", default=None, help="libtdyn_bridge_c.so (default $TDYN_BRIDGE_LIB or target/release)")
    args = ap.parse_args(argv)

    with open(args.scenario, "rb") as f:
        plant = tomllib.load(f)["plant"]
    period_s = plant["period_s"]
    substeps = plant["substeps"]
    arm = plant["arm"]
    timestep = period_s / substeps
    if "urdf" in arm:
        # A URDF arm as plant-sim runs it: the chain of [plant.arm], its start_q_rad, the
        # stiff plane of [plant.table] (none: free space), a 6-axis sensor.
        if args.contact != "bridge":
            raise SystemExit("tdyn_mujoco: --contact mujoco is for the paper's surface ([plant.environment]); "
                             "a URDF arm's [plant.table] is applied by the bridge (--contact bridge)")
        if args.tool:
            raise SystemExit("tdyn_mujoco: a URDF arm's tool point is [plant.arm] tool_link; drop --tool")
        table = plant.get("table")
        env = Plane(table) if table is not None else None
        spec, names = urdf_arm_spec(arm, pathlib.Path(args.scenario).resolve().parent, args.model)
        model = load_model(args.model or arm["urdf"], arm["tool_link"], timestep,
                           arm.get("gravity_mps2", [0.0, 0.0, -9.81]), spec=spec)
        got = [model.joint(i).name for i in range(model.njnt)]
        if got != names:
            raise SystemExit(f"tdyn_mujoco: MuJoCo's joints {got} are not the chain's {names}")
        if "start_q_rad" not in plant:
            raise SystemExit("tdyn_mujoco: [plant] start_q_rad is missing: give the URDF arm's start pose")
        q0 = [float(v) for v in plant["start_q_rad"]]
        force_components = 6
    else:
        env = Environment(plant["environment"])
        model = load_model(args.model or HERE / "paper_arm.xml", args.tool or "tip", timestep,
                           [0.0, 0.0, -arm["gravity_mps2"]],
                           (env, args.tip_radius) if args.contact == "mujoco" else None)
        if model.nv == 2:
            l1, l2 = arm["link_length_m"]
            q0 = planar_ik(plant["start"]["tip_m"], plant["start"].get("elbow", "up"), l1, l2)
        elif not args.q0:
            raise SystemExit(f"tdyn_mujoco: {args.model} has {model.nv} joints: give --q0")
        force_components = 3
    if args.q0:
        q0 = [float(v) for v in args.q0.split(",")]
    if len(q0) != model.nv:
        raise SystemExit(f"tdyn_mujoco: the start pose has {len(q0)} angles for {model.nv} joints")
    def numbers(text, n, what):
        values = [float(v) for v in text.split(",")]
        if len(values) != n:
            raise SystemExit(f"tdyn_mujoco: {what} takes {n} comma-separated numbers, got {text!r}")
        return values

    solref = numbers(args.solref, 2, "--solref") if args.solref else None
    solimp = numbers(args.solimp, 5, "--solimp") if args.solimp else ([0.9, 0.95, 0.001, 0.5, 2.0] if solref else None)
    if (solref or solimp) and args.contact != "mujoco":
        raise SystemExit("tdyn_mujoco: --solref and --solimp set MuJoCo's contact: use them with --contact mujoco")
    p = Plant(model, env, args.contact, q0, solref, solimp)
    if args.contact == "bridge" and env is not None:
        mujoco.set_mjcb_passive(p.passive)

    lockstep = (args.clock or plant.get("clock", "realtime")) == "lockstep"
    b = plant["bridge"]
    bridge = tdyn_bridge.Bridge(
        model.nv,
        prefix=args.prefix,
        lockstep=lockstep,
        period_s=period_s,
        hold_cycles=b.get("hold_cycles", 20),
        status_every_cycles=b.get("status_every_cycles", 100),
        safe_damping_nms_per_rad=b["safe_damping_nms_per_rad"],
        tau_max_nm=b["tau_max_nm"],
        tau_rate_max_nm_per_s=b["tau_rate_max_nm_per_s"],
        simulated=True,
        force_components=force_components,
        library=args.lib,
    )
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))

    # The collector's pauses would stall a real-time period; nothing here builds cycles.
    gc.disable()
    if not lockstep:
        realtime_setup()
    period_ns = int(round(period_s * 1e9))
    next_ns = time.monotonic_ns() + period_ns
    k = 0
    while not stop and (args.cycles == 0 or k < args.cycles):
        q, qd, f, touching = p.reading()
        bridge.publish(q, qd, force_n=f, moment_nm=(0.0, 0.0, 0.0), plant_flags=tdyn_bridge.PLANT_IN_CONTACT if touching else 0)
        if lockstep:
            cmd = None
            while cmd is None and not stop:
                cmd = bridge.wait_torque(0.1)
            if cmd is None:
                break
        else:
            # Watch for the answer until just before the tick, sleep to it, then apply.
            left = (next_ns - time.monotonic_ns()) * 1e-9 - 50e-6
            cmd = bridge.wait_torque(max(left, 0.0))
            delay = (next_ns - time.monotonic_ns()) * 1e-9
            if delay > 0:
                time.sleep(delay)
            next_ns += period_ns
        if cmd.brake:
            p.brake(period_s)
        else:
            p.step(cmd.tau_nm, substeps)
        k += 1
        if args.until_released and bridge.controller().released:
            break

    counts = bridge.counts()
    ctrl = bridge.controller()
    x = p.d.site_xpos[p.site]
    summary = {
        "cycles": counts.cycles,
        "missed_torques": counts.missed_torques,
        "braked_cycles": counts.braked_cycles,
        "safe_cycles": counts.safe_cycles,
        "foreign_torques": counts.foreign_torques,
        "rejected_torques": counts.rejected_torques,
        "saturated_torques": counts.saturated_torques,
        "rate_limited_torques": counts.rate_limited_torques,
        "end_to_end_p50_us": counts.end_to_end.p50_ns / 1000.0,
        "controller_commands": ctrl.commands,
        "controller_released": bool(ctrl.released),
        "tool_m": [float(v) for v in x],
        "contact": args.contact,
        "clock": "lockstep" if lockstep else "realtime",
    }
    bridge.close()
    print("tdyn_mujoco: " + json.dumps(summary))
    if args.summary:
        pathlib.Path(args.summary).write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
