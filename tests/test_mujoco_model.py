"""MuJoCo models built with MjSpec (ftoc.engines.mujoco_model) against ftoc's own dynamics.

The oracle is ftoc's side: ``robot.mass(q)``, ``robot.dynamics(q, qd)`` (C q' + G) and
``robot.end_effector(q)`` (p, J), themselves tested against the closed form (Arm3) and
Pinocchio (URDF robots).  MuJoCo's side: ``mj_fullM``, ``qfrc_bias``, the ee site's position
and ``mj_jacSite``, and the generalised force of the end-effector force, by ``mj_applyFT`` and
through ``xfrc_applied`` (what the engine uses).

Tolerance: every error is measured relative to the largest entry of ftoc's value at that
state and must be below ``RTOL = 1e-12``.  Measured (100 random states per robot): M 4e-15
(URDF robots) and 7e-14 (Arm3: the 2e-15 kg m^2 point inertias MuJoCo needs, against entries
down to ~0.1 kg m^2), bias 8e-15, p and J 2e-15, force 8e-15.  Both sides are exact
rigid-body algorithms in double precision over the same parameters (MuJoCo diagonalises the
inertia tensors and fuses static bodies, Pinocchio merges fixed links: rounding only), so the
bound is rounding with a margin of ten; a modelling difference (a gram, a tenth of a
millimetre, a finger locked at another position) shows at 1e-6 or above.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from ftoc.engines.mujoco_model import (  # noqa: E402
    EE_NAME,
    build_model,
    build_spec,
)
from ftoc.robots import Arm3, UrdfRobot, example_robot_data_path  # noqa: E402

RTOL = 1e-12
PANDA = "panda_description/urdf/panda.urdf"
UR5 = "ur_description/urdf/ur5_robot.urdf"
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")


def _erd(rel: str):
    try:
        return example_robot_data_path(rel)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))


def _robot(name: str):
    """The robots of the oracle tests, by name (URDF robots parsed on demand)."""
    if name.startswith("arm3"):
        return {
            "arm3-point": Arm3(),
            "arm3-rod": Arm3(mass_model="rod"),
            "arm3-point+payload": Arm3(payload=0.25),
            "arm3-rod+payload+scale": Arm3(mass_model="rod", payload=0.4,
                                           mass_scale=(1.0, 1.3, 0.7),
                                           lengths=(0.15, 0.45, 0.25),
                                           masses=(0.6, 0.5, 0.4), g=9.7),
        }[name]
    if name == "panda+1kg":  # scenarios/panda.toml's true robot
        return UrdfRobot.from_urdf(_erd(PANDA), locked_joints=FINGERS,
                                   ee_frame="panda_hand_tcp", payload=1.0)
    if name == "panda-open+1kg+scale":  # fingers welded apart: the slide-lock transform
        return UrdfRobot.from_urdf(_erd(PANDA), locked_joints=FINGERS,
                                   locked_positions=(0.04, 0.03), payload=1.0, mass_scale=1.2)
    if name == "ur5":
        return UrdfRobot.from_urdf(_erd(UR5))
    if name == "ur5-locked-hinges+payload":  # hinge locks mid-chain and above the ee frame
        return UrdfRobot.from_urdf(_erd(UR5), locked_joints=("elbow_joint", "wrist_3_joint"),
                                   locked_positions=(1.1, -0.7), payload=0.5, mass_scale=0.9)
    raise KeyError(name)


ROBOTS = ["arm3-point", "arm3-rod", "arm3-point+payload", "arm3-rod+payload+scale",
          "panda+1kg", "panda-open+1kg+scale", "ur5", "ur5-locked-hinges+payload"]


def _states(n: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-math.pi, math.pi, n), rng.uniform(-3.0, 3.0, n),
               rng.uniform(-50.0, 50.0, 3), float(rng.choice([-1.0, 1.0])))


def _close(actual, expected, what: str) -> None:
    """|actual - expected| <= RTOL * max|expected| (ftoc's value sets the scale)."""
    expected = np.asarray(expected, dtype=float)
    scale = max(float(np.abs(expected).max()), 1e-300)
    err = float(np.abs(np.asarray(actual) - expected).max())
    assert err <= RTOL * scale, f"{what}: max error {err:.3e} > {RTOL:g} * {scale:.3e}"


def _qfrc_of_xfrc(mm, data, q, qd, f, sign) -> np.ndarray:
    """The generalised force MuJoCo derives from set_ee_force (qfrc_smooth with - without)."""
    mm.set_state(data, q, qd)
    mm.set_ee_force(data, np.zeros(3))
    mujoco.mj_forward(mm.model, data)
    base = data.qfrc_smooth.copy()
    mm.set_ee_force(data, f, sign)
    mujoco.mj_forward(mm.model, data)
    out = (data.qfrc_smooth - base)[mm.dof_adr]
    mm.set_ee_force(data, np.zeros(3))
    return out


# --- the oracle -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ROBOTS)
def test_mujoco_dynamics_agree_with_ftoc(name):
    robot = _robot(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # MuJoCo's compiler warnings are UserWarnings
        mm = build_model(robot, dt=1e-4)
    assert mm.n == robot.n and mm.model.nq == mm.model.nv == robot.n
    assert mm.identity_order
    data = mm.make_data()
    for q, qd, f, sign in _states(robot.n, 20, len(name)):
        M, bias, p, J = mm.dynamics(data, q, qd)
        M0, C0, G0 = robot.dynamics(q, qd)
        p0, J0 = robot.end_effector(q)
        _close(M, robot.mass(q), f"{name} M")
        _close(M, M0, f"{name} M")
        _close(bias, C0 @ qd + G0, f"{name} bias")
        _close(p, p0, f"{name} p")
        _close(J, J0, f"{name} J")
        # the ee body's centre of mass is the ee point: xfrc_applied needs no moment
        np.testing.assert_allclose(data.xipos[mm.ee_body], p, rtol=0, atol=1e-15)
        ftoc_force = -sign * J0.T @ f
        _close(mm.ee_generalized_force(data, f, sign), ftoc_force, f"{name} mj_applyFT force")
        _close(_qfrc_of_xfrc(mm, data, q, qd, f, sign), ftoc_force, f"{name} xfrc force")


def test_force_on_another_body_needs_the_moment():
    """The force test can fail: F at the centre of mass of link 7 without the moment
    ``(p - com) x F`` is not ``J^T F``; with it, it is."""
    robot = _robot("panda+1kg")
    mm = build_model(robot, dt=1e-4)
    data = mm.make_data()
    link = mm.model.body_parentid[mm.ee_body]
    q, qd, f, sign = next(_states(robot.n, 1, 5))
    M, bias, p, J = mm.dynamics(data, q, qd)
    expected = -sign * J.T @ f
    F = -sign * f
    com = data.xipos[link].copy()
    for moment, agrees in ((np.zeros(3), False), (np.cross(p - com, F), True)):
        data.xfrc_applied[link] = np.concatenate([F, moment])
        mujoco.mj_forward(mm.model, data)
        data.xfrc_applied[link] = 0.0
        got = data.qfrc_smooth.copy()
        mujoco.mj_forward(mm.model, data)
        got = (got - data.qfrc_smooth)[mm.dof_adr]
        err = np.abs(got - expected).max() / np.abs(expected).max()
        assert (err <= RTOL) == agrees, (moment, err)


# --- URDF details ---------------------------------------------------------------------------
def test_ee_site_is_where_mujocos_own_urdf_puts_the_tcp():
    """The ee site (placed from Pinocchio's frame) against MuJoCo's own unfused URDF bodies."""
    robot = _robot("panda+1kg")
    mm = build_model(robot, dt=1e-4)
    raw = mujoco.MjSpec.from_file(str(robot.path))
    for geom in list(raw.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            raw.delete(geom)
    for mesh in list(raw.meshes):
        raw.delete(mesh)
    raw.compiler.fusestatic = False
    raw_model = raw.compile()
    raw_data = mujoco.MjData(raw_model)
    tcp = raw_model.body("panda_hand_tcp").id
    adr = [raw_model.joint(nm).qposadr[0] for nm in robot.joint_names]
    data = mm.make_data()
    for q, qd, _, _ in _states(robot.n, 5, 3):
        raw_data.qpos[adr] = q
        mujoco.mj_kinematics(raw_model, raw_data)
        mm.set_state(data, q, qd)
        mujoco.mj_kinematics(mm.model, data)
        np.testing.assert_allclose(data.site_xpos[mm.ee_site], raw_data.xpos[tcp], rtol=0,
                                   atol=1e-15)
        np.testing.assert_allclose(data.site_xmat[mm.ee_site], raw_data.xmat[tcp], rtol=0,
                                   atol=1e-14)


def test_what_the_urdf_model_keeps_and_drops():
    robot = _robot("panda+1kg")
    mm = build_model(robot, dt=1e-3, damping=np.arange(7) * 0.1)
    m = mm.model
    # the moving links plus the world and the ee body; fingers, hand and tcp fused into link 7
    assert [m.body(i).name for i in range(m.nbody)] == (
        ["world"] + [f"panda_link{i}" for i in range(1, 8)] + [EE_NAME])
    assert m.nmesh == 0 and m.ngeom == 0
    assert m.neq == 0 and m.nu == 0
    assert not np.any(m.jnt_limited) and not np.any(m.dof_armature)
    assert not np.any(m.dof_frictionloss) and not np.any(m.jnt_stiffness)
    np.testing.assert_array_equal(m.dof_damping, np.arange(7) * 0.1)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and m.opt.timestep == 1e-3
    np.testing.assert_array_equal(m.opt.gravity, [0.0, 0.0, -9.81])
    assert m.body_mass[mm.ee_body] == 1.0 and not np.any(m.body_inertia[mm.ee_body])
    assert mm.regularised == ()


def test_meshes_can_be_kept_without_changing_the_dynamics():
    robot = _robot("panda+1kg")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kept = build_model(robot, dt=1e-4, meshes="keep")
    dropped = build_model(robot, dt=1e-4)
    m = kept.model
    assert m.nmesh > 0 and np.any(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert not np.any(m.geom_contype) and not np.any(m.geom_conaffinity)
    dk, dd = kept.make_data(), dropped.make_data()
    for q, qd, _, _ in _states(robot.n, 3, 4):
        for a, b in zip(kept.dynamics(dk, q, qd), dropped.dynamics(dd, q, qd), strict=True):
            np.testing.assert_array_equal(a, b)


def _urdf(body: str) -> str:
    return f'<?xml version="1.0"?>\n<robot name="r">\n{body}</robot>\n'


def _link(name, mass=None, com="0 0 0", inertia="0 0 0", rpy="0 0 0"):
    if mass is None:
        return f'<link name="{name}"/>\n'
    ixx, iyy, izz = inertia.split()
    return (f'<link name="{name}"><inertial><origin xyz="{com}" rpy="{rpy}"/>'
            f'<mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/>'
            '</inertial></link>\n')


def _joint(name, kind, parent, child, xyz="0 0 0", rpy="0 0 0", axis="0 0 1"):
    limits = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>'
            + ("" if kind == "fixed" else f'<axis xyz="{axis}"/>{limits}') + '</joint>\n')


def test_branching_tree_with_point_masses_and_a_massless_link(tmp_path):
    """A tree on a mount: slides, unaligned axes, rotated inertia frames, the mjMINVAL fixes: zero
    inertia tensors (POINT_INERTIA) and a massless moving link (POINT_MASS)."""
    text = _urdf("".join([
        _link("world"),  # a URDF "world" link, the base mounted on it off the origin
        _joint("mount", "fixed", "world", "base", xyz="0.1 -0.2 0.3", rpy="0.1 0.2 0.3"),
        _link("base", 2.0, "0 0 0.05", "0.01 0.01 0.01"),
        _joint("a", "continuous", "base", "l1", rpy="0.1 0.2 0.3"),
        _link("l1", 1.5, "0.02 0.01 0.2", "0.02 0.03 0.025", rpy="0.4 -0.3 1.1"),
        _joint("b1", "revolute", "l1", "l2", xyz="0.05 0 0.3", axis="0.3 0.5 0.8"),
        _link("l2"),  # massless moving link
        _joint("b2", "prismatic", "l2", "l3", xyz="0.3 0 0", rpy="0 0.5 0", axis="1 0 0"),
        _link("l3", 0.7, "0.05 0 0.02"),  # a point mass, given inertia by the fused tool
        _joint("tip", "fixed", "l3", "tool", xyz="0.1 0.02 0"),
        _link("tool", 0.2, "0.01 0 0", "1e-4 2e-4 2e-4"),
        _joint("c1", "revolute", "l1", "m2", xyz="-0.05 0.1 0.25", axis="0 -0.6 0.8"),
        _link("m2", 0.9, "-0.1 0.05 0", "0.011 0.009 0.013", rpy="1.0 0.5 -0.7"),
        _joint("c2", "prismatic", "m2", "m3", xyz="-0.2 0 0", axis="0.2 -0.3 0.9"),
        _link("m3", 0.5, "0 0 0.05"),  # a point mass
    ]))
    path = tmp_path / "tree.urdf"
    path.write_text(text)
    robot = UrdfRobot.from_urdf(path, ee_frame="tool", payload=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mm = build_model(robot, dt=1e-4)
    assert set(mm.regularised) == {"l2", "m3"}
    assert mm.joint_names == ("a", "b1", "b2", "c1", "c2") and mm.identity_order
    data = mm.make_data()
    for q, qd, f, sign in _states(robot.n, 20, 11):
        M, bias, p, J = mm.dynamics(data, q, qd)
        M0, C0, G0 = robot.dynamics(q, qd)
        p0, J0 = robot.end_effector(q)
        _close(M, M0, "tree M")
        _close(bias, C0 @ qd + G0, "tree bias")
        _close(p, p0, "tree p")
        _close(J, J0, "tree J")
        _close(_qfrc_of_xfrc(mm, data, q, qd, f, sign), -sign * J0.T @ f, "tree force")


def test_ee_frames_on_a_joint_and_on_the_base():
    ur5 = _erd(UR5)
    joint = UrdfRobot.from_urdf(ur5, ee_frame="wrist_2_joint", payload=0.5)
    base = UrdfRobot.from_urdf(ur5, ee_frame="base_link", payload=0.5)
    for robot in (joint, base):
        mm = build_model(robot, dt=1e-4)
        data = mm.make_data()
        for q, qd, _, _ in _states(robot.n, 3, 2):
            M, bias, p, J = mm.dynamics(data, q, qd)
            p0, J0 = robot.end_effector(q)
            _close(M, robot.mass(q), "M")
            np.testing.assert_allclose(p, p0, rtol=0, atol=1e-15)
            np.testing.assert_allclose(J, J0, rtol=0, atol=1e-15)
    assert build_model(base, dt=1e-4).model.body_mass.sum() == pytest.approx(
        build_model(UrdfRobot.from_urdf(ur5), dt=1e-4).model.body_mass.sum())


def test_invalid_arguments_are_refused():
    with pytest.raises(TypeError, match="no MuJoCo model"):
        build_spec(object(), dt=1e-4)
    for kw, msg in (({"dt": 0.0}, "dt"), ({"dt": float("nan")}, "dt"),
                    ({"dt": 1e-4, "meshes": "all"}, "meshes"),
                    ({"dt": 1e-4, "damping": (1.0, 2.0)}, "damping"),
                    ({"dt": 1e-4, "damping": -1.0}, "damping")):
        with pytest.raises(ValueError, match=msg):
            build_spec(Arm3(), **kw)


def test_joint_order_map():
    """ftoc's joint i is MuJoCo's qpos_adr[i] / dof_adr[i] (here a permuted map)."""
    robot = _robot("ur5")
    mm = build_model(robot, dt=1e-4)
    perm = np.array([3, 0, 5, 1, 4, 2])
    pm = dataclasses.replace(mm, joint_names=tuple(mm.joint_names[i] for i in perm),
                             qpos_adr=mm.qpos_adr[perm], dof_adr=mm.dof_adr[perm])
    assert not pm.identity_order
    d1, d2 = mm.make_data(), pm.make_data()
    for q, qd, f, sign in _states(robot.n, 3, 6):
        M, bias, p, J = mm.dynamics(d1, q, qd)
        Mp, biasp, pp, Jp = pm.dynamics(d2, q[perm], qd[perm])
        np.testing.assert_array_equal(Mp, M[np.ix_(perm, perm)])
        np.testing.assert_array_equal(biasp, bias[perm])
        np.testing.assert_array_equal(pp, p)
        np.testing.assert_array_equal(Jp, J[:, perm])
        np.testing.assert_array_equal(pm.ee_generalized_force(d2, f, sign),
                                      mm.ee_generalized_force(d1, f, sign)[perm])


@pytest.mark.parametrize("name", ["arm3-point", "panda+1kg"])
def test_rk4_steps_with_force_and_damping_are_ftocs(name):
    """MuJoCo's RK4 (torque in qfrc_applied, damping, the ee force through set_ee_force)
    against a classical RK4 of ftoc's ``M q'' + C q' + G + s J^T f + b q' = tau``: the force
    is re-evaluated at every stage (its point is the ee body's centre of mass)."""
    robot = _robot(name)
    n, dt, steps = robot.n, 1e-3, 50
    b = np.linspace(0.2, 0.8, n)
    mm = build_model(robot, dt=dt, damping=b)
    data = mm.make_data()
    rng = np.random.default_rng(1)
    q, qd = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
    q0 = q.copy()
    tau, f, sign = rng.uniform(-2.0, 2.0, n), np.array([5.0, -3.0, 20.0]), -1.0

    def accel(x, v):
        M, C, G = robot.dynamics(x, v)
        _, J = robot.end_effector(x)
        return np.linalg.solve(M, tau - C @ v - G - sign * J.T @ f - b * v)

    mm.set_state(data, q, qd)
    data.qfrc_applied[mm.dof_adr] = tau
    mm.set_ee_force(data, f, sign)
    for _ in range(steps):
        k1q, k1v = qd, accel(q, qd)
        k2q, k2v = qd + dt / 2 * k1v, accel(q + dt / 2 * k1q, qd + dt / 2 * k1v)
        k3q, k3v = qd + dt / 2 * k2v, accel(q + dt / 2 * k2q, qd + dt / 2 * k2v)
        k4q, k4v = qd + dt * k3v, accel(q + dt * k3q, qd + dt * k3v)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        mujoco.mj_step(mm.model, data)
    assert np.abs(q - q0).max() > 1e-2  # the arm moved
    np.testing.assert_allclose(data.qpos[mm.qpos_adr], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(data.qvel[mm.dof_adr], qd, rtol=0, atol=1e-11)
