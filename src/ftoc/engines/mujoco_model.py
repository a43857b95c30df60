"""MuJoCo models of ftoc's robots, built with ``mujoco.MjSpec`` (no MJCF text).

:func:`build_spec` turns a robot model of ftoc into an ``MjSpec``; :func:`build_model` compiles
it into a :class:`MujocoModel` (the ``MjModel``, the end-effector body and site ids and the
map from ftoc's joint order to MuJoCo's).  The model is the *true robot* only: masses,
inertias, kinematics, gravity and, optionally, viscous joint damping.  What the plant engine
adds at run time (torques, friction, the end-effector force) goes through ``qfrc_applied``
and ``xfrc_applied``; :meth:`MujocoModel.set_ee_force` applies ftoc's force convention.

Common to every robot
---------------------
* integrator RK4 (``mjINT_RK4``) at the step ``dt``; contacts, the constraint solver (joint
  limits, equality constraints, friction loss) and auto-reset disabled: ftoc's plant has no
  contact, no limit and no constraint;
* no armature, no stiffness, no friction loss, no actuator force limit and no gravity
  compensation; joint damping only if given (``damping``, N m s/rad or N s/m per joint);
* ``inertiafromgeom`` off: geoms carry no mass (they are visual; ``contype = conaffinity =
  0``); ``balanceinertia`` off: an inertia violating the triangle inequality is refused by
  MuJoCo's compiler (the error is raised) rather than changed behind ftoc's back;
* a static body ``EE_NAME`` welded at the end-effector point, with the site ``EE_NAME`` at its
  origin.  Its only mass is the payload, a point mass at its origin (zero rotational inertia:
  MuJoCo accepts that for a body without joints), and with no mass its centre of mass is
  still its origin.  So the body's centre of mass *is* the end-effector point, and
  ``xfrc_applied`` on it (applied by MuJoCo at the centre of mass, through the Jacobian of
  that point re-evaluated at every RK4 stage) is a force at the end-effector point with no
  moment term: ``qfrc = J(q)^T F`` exactly, as ftoc's ``s J^T f`` with ``F = -s f``.
  (``xfrc_applied`` on a body whose centre of mass is elsewhere would need the moment
  ``(p_ee - com) x F``, which MuJoCo would hold constant over the step although the lever
  arm rotates: a first-order error, 9e-6 rad after 50 steps of 1 ms on the Panda, against
  1e-16 here.)

Point masses (compiler check "mass and inertia of moving bodies must be larger than
mjMINVAL"): MuJoCo refuses a body *with joints* whose mass or any principal moment of
inertia is below ``mjMINVAL`` = 1e-15.  Each such moving body gets, explicitly, the rotational
inertia ``POINT_INERTIA * I`` (2e-15 kg m^2, added to its tensor: a point mass, or a slender
rod about its axis) and, if massless, the mass :data:`POINT_MASS` (2e-15 kg) at its centre of
mass; :attr:`MujocoModel.regularised` lists them.  ``M`` then differs from ftoc's by about
1e-14 (the Arm3's point masses and rods; a URDF with zero inertia tensors).  Real robots
(Panda, UR5) need nothing.  These are the only inertia-related adjustments: MuJoCo 4.0.1
prints no compiler warning for any of ftoc's robots (tested).

The paper's arm (:class:`~ftoc.robots.arm3.Arm3`)
-------------------------------------------------
Bodies ``link1..link3`` with hinges ``q1..q3``: joint 1 a yaw about z at the base, joint 2 an
axis ``-y`` at height ``l1`` (positive ``q2`` raises the arm), joint 3 parallel at the end of
link 2; links along ``+z`` / ``+x`` of their frames; point masses at the distal link ends or
uniform slender rods (inertia ``m l^2 / 12`` about the transverse axes), times
``mass_scale``; the payload at the tip; gravity ``(0, 0, -g)``.  The same model as the MJCF
text of ``arm3_mjcf`` it replaces: without payload M, bias, J and q'' are
bitwise equal; with one M differs by 2e-15 (the MJCF gives the payload POINT_INERTIA, this
model exactly 0).  One deliberate difference: the MJCF ee body of an arm *without* payload
has no ``<inertial>``, and MuJoCo then puts its centre of mass ``l3`` beyond the tip (ipos =
its pos), where ``xfrc_applied`` acted; here ``ipos = 0`` is explicit.

URDF robots (:class:`~ftoc.robots.urdf.UrdfRobot`)
--------------------------------------------------
1. ``MjSpec.from_file(path)``: MuJoCo's own URDF parser (visual elements discarded, one body
   per link, fixed joints as bodies without joints, continuous joints as unlimited hinges,
   ``<mimic>`` as joint equality constraints);
2. geoms: ``meshes="drop"`` (default) deletes the mesh geoms and mesh assets, so that no
   mesh file is read (``package://`` paths rarely resolve), and lets the compiler discard
   the other geoms (``discardvisual``: they are all visual-only); ``"keep"`` keeps every
   geom and resolves each mesh file (``package://<pkg>/...`` below an ancestor folder of
   the URDF named ``<pkg>``, then example-robot-data's installed folder; relative paths
   from the URDF's folder), for rendering.  Geoms never carry mass or collide;
3. equality constraints (``<mimic>``) deleted: ftoc's plant, like Pinocchio's URDF parser,
   treats a mimic joint as an independent joint (or it is locked);
4. locked joints: the joint is deleted and its child body posed at the locked position
   (``locked_positions``, zero by default, the neutral configuration Pinocchio's
   ``buildReducedModel`` uses), i.e. the body is welded there.  Keeping the joint and
   holding it would need an equality constraint (the solver, which is off) or a stiff
   actuator (a fast mode RK4 would have to resolve): welding is exact and keeps
   ``nq = nv = robot.n``;
5. ``mass_scale`` multiplies every link's mass and inertia tensor (as ftoc does; not the
   payload);
6. ``MjSpec.fuse_static``: every body without joints is merged into its parent (MuJoCo's
   parallel-axis sums, independent of Pinocchio's), the fewest bodies for the simulation;
7. the body ``EE_NAME`` is added to the MuJoCo body of the ee frame's parent joint (the body
   of a URDF link *is* the frame of its parent joint, in MuJoCo as in Pinocchio), at the
   frame's placement in that joint frame as Pinocchio computes it (so ``ee_frame`` may name a
   link, a fixed or a moving joint, also below a locked joint; for the Panda's TCP the site
   coincides with MuJoCo's own unfused ``panda_hand_tcp`` body, tested); an ee frame on the
   fixed base gets no payload, as in ftoc;
8. gravity: ftoc's (Pinocchio's) ``(0, 0, -9.81)`` read from the robot's parameters.

Joint order: MuJoCo numbers joints depth-first in body order, Pinocchio depth-first in the
URDF's order; both equal for serial arms.  :class:`MujocoModel` maps them by joint *name*
(MuJoCo keeps the URDF joint names, as Pinocchio does): ``qpos_adr[i]`` / ``dof_adr[i]`` are
the MuJoCo addresses of ftoc's joint ``i``, ``identity_order`` says whether the map is the
identity.  Every URDF joint ftoc keeps is a hinge or a slide, so ``nq = nv = n``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ftoc._optional import require
from ftoc.robots.arm3 import Arm3
from ftoc.robots.base import RobotModel
from ftoc.robots.tree import FP_GRAVITY
from ftoc.robots.urdf import UrdfRobot, example_robot_data_path

__all__ = ["EE_NAME", "MESH_MODES", "POINT_INERTIA", "POINT_MASS", "MujocoModel",
           "build_model", "build_spec"]

#: name of the end-effector body and site of every model
EE_NAME = "ftoc_ee"

#: what :func:`build_spec` does with a URDF's mesh geoms
MESH_MODES = ("drop", "keep")

#: rotational inertia (kg m^2) added to moving bodies with a principal moment below mjMINVAL
POINT_INERTIA = 2e-15

#: mass (kg) given to massless moving bodies (MuJoCo needs > mjMINVAL = 1e-15)
POINT_MASS = 2e-15



def mujoco_module():
    """The ``mujoco`` module: ftoc imports MuJoCo here only (the ``[mujoco]`` extra, 4.0 or
    later), so that a missing or too old MuJoCo gives one message naming the extra."""
    mj = require("mujoco", "mujoco", "the MuJoCo plant engine")
    if not hasattr(mj.MjSpec, "fuse_static"):  # pragma: no cover - older MuJoCo
        raise ImportError(f"ftoc's MuJoCo models need MjSpec.fuse_static (MuJoCo 4.0 or later; "
                          f"tested with 4.0.1), found MuJoCo {mj.__version__}")
    return mj


# --- the compiled model ----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MujocoModel:
    """A compiled MuJoCo model of an ftoc robot, with the ids and maps the engine needs.

    Attributes
    ----------
    model : mujoco.MjModel
    spec : mujoco.MjSpec
        The spec it was compiled from.  ``spec.to_xml()`` is a readable record, not an
        exact one: MuJoCo writes about six significant digits (the Panda's masses come back
        5e-6 kg off), so never rebuild the plant from it.
    ee_body, ee_site : int
        Ids of the end-effector body (its centre of mass is the end-effector point) and site.
    joint_names : tuple of str
        ftoc's joints, in ftoc's order.
    qpos_adr, dof_adr : ndarray of int, shape (n,)
        MuJoCo's ``qpos`` / ``qvel`` address of ftoc's joint ``i``.
    regularised : tuple of str
        Moving bodies given :data:`POINT_INERTIA` (and :data:`POINT_MASS`) for MuJoCo.
    """

    model: Any
    spec: Any
    ee_body: int
    ee_site: int
    joint_names: tuple[str, ...]
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    regularised: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def identity_order(self) -> bool:
        """True if MuJoCo's joint order is ftoc's (``qpos[:n]`` is ftoc's ``q``)."""
        k = np.arange(self.n)
        return bool(np.array_equal(self.qpos_adr, k) and np.array_equal(self.dof_adr, k))

    def make_data(self):
        """A fresh ``mujoco.MjData`` of the model."""
        return mujoco_module().MjData(self.model)

    def set_state(self, data, q, qd) -> None:
        """Write ftoc's ``q`` (rad or m) and ``q'`` into ``data.qpos`` and ``data.qvel``."""
        data.qpos[self.qpos_adr] = q
        data.qvel[self.dof_adr] = qd

    def set_ee_force(self, data, f, sign: float = 1.0) -> None:
        """Apply ftoc's end-effector force ``f`` (base frame, N) through ``xfrc_applied``.

        ftoc's plant is ``M q'' + C q' + G + s J^T f + fric = tau``, so the physical force on
        the end-effector point is ``F = -s f``.  It is applied to the end-effector body, whose
        centre of mass is that point: no moment, and MuJoCo re-evaluates the point's Jacobian
        at every RK4 stage.  Held until changed.
        """
        xfrc = data.xfrc_applied[self.ee_body]
        xfrc[:3] = -float(sign) * np.asarray(f, dtype=float)
        xfrc[3:] = 0.0

    def ee_generalized_force(self, data, f, sign: float = 1.0) -> np.ndarray:
        """``J^T F`` with ``F = -s f`` at the end-effector point, by ``mj_applyFT`` (ftoc's
        joint order), at ``data``'s current state (call ``mj_forward``, or ``mj_kinematics``
        and ``mj_comPos``, first)."""
        mj = mujoco_module()
        qfrc = np.zeros(self.model.nv)
        force = -float(sign) * np.asarray(f, dtype=float)
        mj.mj_applyFT(self.model, data, force, np.zeros(3),
                      data.site_xpos[self.ee_site].copy(), self.ee_body, qfrc)
        return qfrc[self.dof_adr]

    def dynamics(self, data, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """MuJoCo's ``M`` (``mj_fullM``), bias ``C q' + G`` (``qfrc_bias``), end-effector
        position ``p`` and linear Jacobian ``J`` (``mj_jacSite``) at ``(q, q')``, in ftoc's
        joint order.  Sets ``data``'s state and runs ``mj_forward``."""
        mj = mujoco_module()
        m = self.model
        self.set_state(data, q, qd)
        mj.mj_forward(m, data)
        M = np.zeros((m.nv, m.nv))
        mj.mj_fullM(m, data, M)
        jacp = np.zeros((3, m.nv))
        mj.mj_jacSite(m, data, jacp, None, self.ee_site)
        d = self.dof_adr
        return (M[np.ix_(d, d)], data.qfrc_bias[d].copy(),
                data.site_xpos[self.ee_site].copy(), jacp[:, d])


# --- builders --------------------------------------------------------------------------------
def build_spec(robot: RobotModel, *, dt: float, damping=None, meshes: str = "drop"):
    """The ``mujoco.MjSpec`` of ``robot`` (see the module docstring for what it contains).

    Parameters
    ----------
    robot : Arm3 or UrdfRobot
        The true robot (payload and mass scaling included).
    dt : float
        The model's time step (s); the integrator is RK4.
    damping : float or sequence of n floats, optional
        Viscous joint damping per joint in ftoc's joint order (MuJoCo's passive damping,
        evaluated at every RK4 stage); default none.
    meshes : {"drop", "keep"}
        A URDF's mesh geoms: deleted (no file read) or kept (files resolved); ignored for an
        Arm3.

    Returns
    -------
    mujoco.MjSpec
        Not yet compiled.

    Raises
    ------
    TypeError
        If ``robot`` is neither an Arm3 nor a UrdfRobot.
    ValueError
        If ``dt``, ``damping`` or ``meshes`` are invalid, or the URDF's joints are not
        ftoc's.
    FileNotFoundError
        If ``meshes="keep"`` and a mesh file cannot be found.
    """
    return _build_spec(robot, dt, damping, meshes)[0]


def _build_spec(robot: RobotModel, dt: float, damping, meshes: str):
    """:func:`build_spec`'s spec and the names of the regularised bodies."""
    mj = mujoco_module()
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt must be a number, got {dt!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    if meshes not in MESH_MODES:
        raise ValueError(f"meshes must be one of {MESH_MODES}, got {meshes!r}")
    if isinstance(robot, Arm3):
        d = _damping(damping, 3)
        spec, regularised = _arm3_spec(mj, robot, d)
        gravity = (0.0, 0.0, -float(robot.g))
    elif isinstance(robot, UrdfRobot):
        d = _damping(damping, robot.n)
        spec, regularised = _urdf_spec(mj, robot, d, meshes)
        gravity = tuple(float(x) for x in robot.fparams[FP_GRAVITY:FP_GRAVITY + 3])
    else:
        raise TypeError(f"no MuJoCo model for a {type(robot).__name__}; "
                        "supported: Arm3, UrdfRobot")
    _set_options(mj, spec, dt, gravity)
    return spec, tuple(regularised)


def build_model(robot: RobotModel, *, dt: float, damping=None,
                meshes: str = "drop") -> MujocoModel:
    """Compile :func:`build_spec`'s spec into a :class:`MujocoModel` (same arguments).

    Raises
    ------
    ValueError
        As :func:`build_spec`, or if MuJoCo's compiler refuses the model (its message is
        included), or the compiled joints are not ftoc's hinges and slides.
    """
    mj = mujoco_module()
    spec, regularised = _build_spec(robot, dt, damping, meshes)
    try:
        model = spec.compile()
    except ValueError as err:
        raise ValueError(f"MuJoCo could not compile the model of the {type(robot).__name__}: "
                         f"{err}") from err
    names = _joint_names(robot)
    n = len(names)
    if model.njnt != n or model.nq != n or model.nv != n:
        raise ValueError(f"the MuJoCo model has {model.njnt} joints, nq = {model.nq}, "
                         f"nv = {model.nv}; ftoc's robot has {n} joints")
    jids = [model.joint(nm).id for nm in names]
    ok = {int(mj.mjtJoint.mjJNT_HINGE), int(mj.mjtJoint.mjJNT_SLIDE)}
    if any(int(model.jnt_type[j]) not in ok for j in jids):
        raise ValueError("every joint of the MuJoCo model must be a hinge or a slide")
    qpos_adr = np.array([model.jnt_qposadr[j] for j in jids], dtype=np.int64)
    dof_adr = np.array([model.jnt_dofadr[j] for j in jids], dtype=np.int64)
    qpos_adr.setflags(write=False)
    dof_adr.setflags(write=False)
    return MujocoModel(model=model, spec=spec, ee_body=model.body(EE_NAME).id,
                       ee_site=model.site(EE_NAME).id, joint_names=names, qpos_adr=qpos_adr,
                       dof_adr=dof_adr, regularised=regularised)


# --- helpers ---------------------------------------------------------------------------------
def _joint_names(robot: RobotModel) -> tuple[str, ...]:
    if isinstance(robot, Arm3):
        return ("q1", "q2", "q3")
    return tuple(robot.joint_names)


def _damping(damping, n: int) -> np.ndarray:
    if damping is None:
        return np.zeros(n)
    d = np.asarray(damping, dtype=float)
    if d.ndim > 1 or (d.ndim == 1 and d.shape[0] != n):
        raise ValueError(f"damping must be a scalar or have {n} entries, got shape {d.shape}")
    d = np.broadcast_to(d, (n,)).copy()
    if not np.all(np.isfinite(d) & (d >= 0.0)):
        raise ValueError(f"damping must be finite and >= 0, got {d}")
    return d


def _set_options(mj, spec, dt: float, gravity) -> None:
    opt = spec.option
    opt.timestep = dt
    opt.integrator = mj.mjtIntegrator.mjINT_RK4
    opt.gravity = np.asarray(gravity, dtype=float)
    bits = mj.mjtDisableBit
    opt.disableflags = int(bits.mjDSBL_CONTACT) | int(bits.mjDSBL_CONSTRAINT) | int(
        bits.mjDSBL_AUTORESET)
    comp = spec.compiler
    comp.inertiafromgeom = mj.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    comp.balanceinertia = False
    comp.fusestatic = False  # fused explicitly (URDF) before the ee body is added


def _plain_joint(mj, joint, damping: float) -> None:
    """No limit, spring, armature, friction loss or force limit; damping as given."""
    joint.damping = np.array([damping, 0.0, 0.0])[:len(joint.damping)]
    joint.stiffness = np.zeros_like(np.asarray(joint.stiffness, dtype=float))
    joint.springdamper = np.zeros_like(np.asarray(joint.springdamper, dtype=float))
    joint.armature = 0.0
    joint.frictionloss = 0.0
    joint.margin = 0.0
    joint.limited = mj.mjtLimited.mjLIMITED_FALSE
    joint.actfrclimited = mj.mjtLimited.mjLIMITED_FALSE
    joint.actgravcomp = False


def _set_inertial(body, mass: float, ipos, diag) -> None:
    body.explicitinertial = True
    body.mass = float(mass)
    body.ipos = np.asarray(ipos, dtype=float)
    body.iquat = np.array([1.0, 0.0, 0.0, 0.0])
    body.inertia = np.asarray(diag, dtype=float)
    body.fullinertia = np.array([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0])


def _visual(geom) -> None:
    geom.contype = 0
    geom.conaffinity = 0
    geom.group = 1


def _ee_body(parent, pos, quat, mass: float):
    """The end-effector body: the payload (a point mass) at its origin, and the site."""
    ee = parent.add_body(name=EE_NAME, pos=np.asarray(pos, dtype=float),
                         quat=np.asarray(quat, dtype=float))
    _set_inertial(ee, mass, np.zeros(3), np.zeros(3))
    ee.add_site(name=EE_NAME, pos=np.zeros(3), size=np.array([0.01, 0.0, 0.0]))
    return ee


def _regularise(mj, spec) -> list[str]:
    """Give moving bodies below mjMINVAL a point inertia (and mass); their names."""
    minval = mj.mjMINVAL
    out = []
    for body in spec.bodies:
        if not body.joints:
            continue
        full = np.asarray(body.fullinertia, dtype=float)
        if math.isnan(full[0]):
            moments = np.asarray(body.inertia, dtype=float)
        else:
            xx, yy, zz, xy, xz, yz = full
            moments = np.linalg.eigvalsh(np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]))
        changed = False
        if body.mass < minval:
            body.mass = POINT_MASS
            changed = True
        if moments.min() < minval:
            if math.isnan(full[0]):
                body.inertia = np.asarray(body.inertia, dtype=float) + POINT_INERTIA
            else:
                full[:3] += POINT_INERTIA
                body.fullinertia = full
            changed = True
        if changed:
            out.append(body.name)
    return out


# --- the paper's arm ---------------------------------------------------------------------------
def _arm3_spec(mj, arm: Arm3, damping: np.ndarray):
    spec = mj.MjSpec()
    spec.modelname = "ftoc_arm3"
    l1, l2, l3 = arm.lengths
    masses = [m * s for m, s in zip(arm.masses, arm.mass_scale, strict=True)]
    rod = arm.mass_model == "rod"
    # name, joint, body position, joint axis, axis along the link (0 = x, 2 = z), length, radius
    links = (("link1", "q1", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 2, l1, 0.02),
             ("link2", "q2", (0.0, 0.0, l1), (0.0, -1.0, 0.0), 0, l2, 0.015),
             ("link3", "q3", (l2, 0.0, 0.0), (0.0, -1.0, 0.0), 0, l3, 0.01))
    parent = spec.worldbody
    for (name, jname, pos, axis, along, length, radius), mass, d in zip(
            links, masses, damping, strict=True):
        body = parent.add_body(name=name, pos=np.array(pos))
        joint = body.add_joint(name=jname, type=mj.mjtJoint.mjJNT_HINGE, axis=np.array(axis))
        _plain_joint(mj, joint, float(d))
        tip = np.zeros(3)
        tip[along] = length
        inertia = np.zeros(3)
        if rod:  # uniform slender rod: m l^2 / 12 about the transverse axes, 0 about its own
            inertia[:] = mass * length**2 / 12.0
            inertia[along] = 0.0
        _set_inertial(body, mass, tip / 2.0 if rod else tip, inertia)
        geom = body.add_geom(type=mj.mjtGeom.mjGEOM_CAPSULE,
                             fromto=np.concatenate([np.zeros(3), tip]),
                             size=np.array([radius, 0.0, 0.0]))
        _visual(geom)
        parent = body
    regularised = _regularise(mj, spec)
    _ee_body(parent, (l3, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), float(arm.payload))
    return spec, regularised


# --- URDF robots -------------------------------------------------------------------------------
def _resolve_mesh(name: str, urdf_dir: Path) -> Path:
    """The file of a URDF mesh reference (``package://``, ``file://`` or a path)."""
    tried: list[Path] = []
    if name.startswith("package://"):
        pkg, _, rest = name[len("package://"):].partition("/")
        for folder in (urdf_dir, *urdf_dir.parents):
            if folder.name == pkg:
                tried.append(folder / rest)
        if pkg == "example-robot-data" and rest.startswith("robots/"):
            try:
                return example_robot_data_path(rest[len("robots/"):])
            except FileNotFoundError:
                pass
    elif name.startswith("file://"):
        tried.append(Path(name[len("file://"):]))
    else:
        tried.append(Path(name) if Path(name).is_absolute() else urdf_dir / name)
    for cand in tried:
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"mesh {name!r} not found (tried: {[str(t) for t in tried]}); "
                            "use meshes='drop'")


def _lock(mj, joint, value: float) -> None:
    """Weld the joint's body at the joint position ``value`` (then delete the joint)."""
    body = joint.parent
    if len(body.joints) != 1:
        raise ValueError(f"cannot lock joint {joint.name!r}: its body has several joints")
    quat = np.asarray(body.quat, dtype=float)
    quat = quat / np.linalg.norm(quat)
    R = np.empty(9)
    mj.mju_quat2Mat(R, quat)
    R = R.reshape(3, 3)
    axis = np.asarray(joint.axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    v = float(value) - float(joint.ref)
    pos = np.asarray(body.pos, dtype=float)
    if joint.type == mj.mjtJoint.mjJNT_SLIDE:
        body.pos = pos + R @ (axis * v)
    elif joint.type == mj.mjtJoint.mjJNT_HINGE:
        qa = np.empty(4)
        mj.mju_axisAngle2Quat(qa, axis, v)
        Ra = np.empty(9)
        mj.mju_quat2Mat(Ra, qa)
        anchor = np.asarray(joint.pos, dtype=float)
        body.pos = pos + R @ (anchor - Ra.reshape(3, 3) @ anchor)
        qn = np.empty(4)
        mj.mju_mulQuat(qn, quat, qa)
        body.quat = qn
    else:
        raise ValueError(f"cannot lock joint {joint.name!r} of MuJoCo type {joint.type}")


def _urdf_spec(mj, robot: UrdfRobot, damping: np.ndarray, meshes: str):
    spec = mj.MjSpec.from_file(str(robot.path))
    urdf_dir = Path(robot.path).resolve().parent
    # 2. meshes
    for geom in list(spec.geoms):
        if geom.type == mj.mjtGeom.mjGEOM_MESH and meshes == "drop":
            spec.delete(geom)
        else:
            _visual(geom)
    for mesh in list(spec.meshes):
        if meshes == "drop":
            spec.delete(mesh)
        else:
            mesh.file = str(_resolve_mesh(mesh.file, urdf_dir))
    # visual-only geoms (all of them: none collides) are discarded by the compiler unless kept
    spec.compiler.discardvisual = meshes == "drop"
    # 3. no constraint in ftoc's plant
    for eq in list(spec.equalities):
        spec.delete(eq)
    # 4. locked joints, welded at their positions
    values = robot.locked_positions or (0.0,) * len(robot.locked_joints)
    for name, value in zip(robot.locked_joints, values, strict=True):
        joint = spec.joint(name)
        if joint is None:
            raise ValueError(f"MuJoCo's URDF parser has no joint {name!r} to lock")
        _lock(mj, joint, value)
        spec.delete(joint)
    # joints: ftoc's, plain
    names = tuple(robot.joint_names)
    index = {nm: i for i, nm in enumerate(names)}
    found = [j.name for j in spec.joints]
    if sorted(found) != sorted(names):
        raise ValueError(f"MuJoCo's joints {found} are not ftoc's {list(names)}")
    for joint in spec.joints:
        _plain_joint(mj, joint, float(damping[index[joint.name]]))
    # 5. mass scaling, no gravity compensation
    scale = float(robot.mass_scale)
    for body in spec.bodies:
        body.gravcomp = 0.0
        if body.name == "world":
            continue
        body.mass = body.mass * scale
        body.inertia = np.asarray(body.inertia, dtype=float) * scale
        body.fullinertia = np.asarray(body.fullinertia, dtype=float) * scale
    # 6. static bodies merged into their parents
    spec.compiler.fusestatic = False  # fuse_static acts only with the compile-time fusion off
    spec.fuse_static()
    regularised = _regularise(mj, spec)
    # 7. the end-effector body at Pinocchio's frame placement in its parent joint's frame
    pmodel, fid = robot.pinocchio_model()
    frame = pmodel.frames[fid]
    pj = int(frame.parentJoint)
    parent = spec.worldbody if pj == 0 else spec.joint(pmodel.names[pj]).parent
    quat = np.empty(4)
    mj.mju_mat2Quat(quat, np.ascontiguousarray(frame.placement.rotation, dtype=float).ravel())
    _ee_body(parent, np.asarray(frame.placement.translation, dtype=float), quat,
             robot.payload if pj > 0 else 0.0)
    return spec, regularised
