"""URDF manipulators (ftoc.robots.UrdfRobot, kernels of ftoc.robots.tree) against Pinocchio.

Pinocchio is the oracle: M (crba), C (computeCoriolisMatrix), G (computeGeneralizedGravity),
p (framesForwardKinematics) and J (computeFrameJacobian, LOCAL_WORLD_ALIGNED) at random
configurations, for the Panda (fingers locked), the UR5, a branching tree exercising every
supported joint type, and the paper's 3-DOF arm written as a URDF, which must also match the
closed form of ftoc.robots.Arm3.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from ftoc.robots import Arm3, UrdfRobot, example_robot_data_path  # noqa: E402
from ftoc.robots.model import KIND_TREE, robot_all  # noqa: E402

PANDA_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
TOL = 1e-9


def _erd(rel: str):
    try:
        return example_robot_data_path(rel)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def panda() -> UrdfRobot:
    return UrdfRobot.from_urdf(_erd("panda_description/urdf/panda.urdf"),
                               locked_joints=PANDA_FINGERS)


@pytest.fixture(scope="module")
def ur5() -> UrdfRobot:
    return UrdfRobot.from_urdf(_erd("ur_description/urdf/ur5_robot.urdf"))


# --- URDF text of the test robots -------------------------------------------------------
def _link(name: str, mass: float | None = None, com=(0.0, 0.0, 0.0),
          inertia=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) -> str:
    if mass is None:
        return f'  <link name="{name}"/>\n'
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return (f'  <link name="{name}"><inertial><origin xyz="{com[0]} {com[1]} {com[2]}" '
            f'rpy="0 0 0"/><mass value="{mass}"/><inertia ixx="{ixx}" ixy="{ixy}" '
            f'ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial></link>\n')


def _joint(name: str, kind: str, parent: str, child: str, xyz=(0.0, 0.0, 0.0),
           rpy=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)) -> str:
    s = (f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/>'
         f'<child link="{child}"/><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" '
         f'rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/>')
    if kind not in ("fixed", "floating"):
        s += f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
    if kind in ("revolute", "prismatic"):
        s += '<limit lower="-3" upper="3" effort="100" velocity="10"/>'
    return s + "</joint>\n"


def _urdf(name: str, body: str) -> str:
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n{body}</robot>\n'


def arm3_urdf(l1: float = 0.1, l2: float = 0.5, l3: float = 0.2, m: float = 0.5) -> str:
    """The paper's arm: yaw about z at the base, then two parallel elevation axes.

    The elevation axes are -y so that a positive q2 raises the arm (p_z = l1 + l2 sin q2 + ...);
    point masses at the distal link ends, zero inertia tensors; joint 1 is continuous.
    """
    return _urdf("arm3", "".join([
        _link("base"),
        _joint("joint1", "continuous", "base", "link1"),
        _link("link1", m, (0.0, 0.0, l1)),
        _joint("joint2", "revolute", "link1", "link2", xyz=(0.0, 0.0, l1), axis=(0, -1, 0)),
        _link("link2", m, (l2, 0.0, 0.0)),
        _joint("joint3", "revolute", "link2", "link3", xyz=(l2, 0.0, 0.0), axis=(0, -1, 0)),
        _link("link3", m, (l3, 0.0, 0.0)),
        _joint("ee_joint", "fixed", "link3", "ee", xyz=(l3, 0.0, 0.0)),
        _link("ee"),
    ]))


def tree_urdf() -> str:
    """A branching robot: every supported joint type, unaligned axes, rotated placements,
    fixed joints (merged bodies) and full inertia tensors."""
    I1 = (0.02, 0.03, 0.025, 0.001, -0.002, 0.0015)
    I2 = (0.011, 0.009, 0.013, -0.0007, 0.0004, 0.0009)
    return _urdf("tree", "".join([
        _link("world"),
        _joint("mount", "fixed", "world", "base", xyz=(0.1, -0.2, 0.3), rpy=(0.1, 0.2, 0.3)),
        _link("base", 2.0, (0.0, 0.0, 0.05), I1),
        _joint("j1", "revolute", "base", "l1", xyz=(0.0, 0.0, 0.1), rpy=(0.0, 0.0, 0.4)),
        _link("l1", 1.5, (0.02, 0.01, 0.2), I1),
        _joint("j2a", "revolute", "l1", "l2a", xyz=(0.05, 0.0, 0.3), rpy=(0.3, -0.2, 0.1),
               axis=(0.3, 0.5, 0.8)),
        _link("l2a", 1.2, (0.15, 0.02, -0.01), I2),
        _joint("j3a", "prismatic", "l2a", "l3a", xyz=(0.3, 0.0, 0.0), rpy=(0.0, 0.5, 0.0),
               axis=(1, 0, 0)),
        _link("l3a", 0.7, (0.05, 0.0, 0.02), I2),
        _joint("j4a", "revolute", "l3a", "l4a", xyz=(0.1, 0.02, 0.0), axis=(0, 0, -1)),
        _link("l4a", 0.4, (0.03, 0.01, 0.0), I2),
        _joint("tool_a", "fixed", "l4a", "tool", xyz=(0.08, 0.0, 0.01), rpy=(0.2, 0.0, 0.0)),
        _link("tool", 0.3, (0.01, 0.0, 0.02), I2),
        _joint("j2b", "continuous", "l1", "l2b", xyz=(-0.05, 0.1, 0.25), rpy=(-0.4, 0.0, 0.2),
               axis=(0.0, -0.6, 0.8)),
        _link("l2b", 0.9, (-0.1, 0.05, 0.0), I1),
        _joint("j3b", "prismatic", "l2b", "l3b", xyz=(-0.2, 0.0, 0.0), axis=(0, 0, -1)),
        _link("l3b", 0.5, (0.0, 0.0, 0.05), I2),
        _joint("j4b", "prismatic", "l3b", "l4b", xyz=(0.0, 0.1, 0.0), axis=(0.2, -0.3, 0.9)),
        _link("l4b", 0.3, (0.02, 0.0, 0.01), I1),
    ]))


@pytest.fixture
def write_urdf(tmp_path):
    """Factory: write URDF text to a file and return its path."""
    def write(text: str, name: str = "robot.urdf"):
        path = tmp_path / name
        path.write_text(text)
        return path
    return write


# --- the oracle ---------------------------------------------------------------------------
def pinocchio_terms(robot: UrdfRobot, q, qd):
    """M, C, G, p, J of ``robot`` by Pinocchio's own algorithms, on its Pinocchio model."""
    model, fid = robot.pinocchio_model()
    data = model.createData()
    qp = robot.pinocchio_configuration(q)
    M = pin.crba(model, data, qp)
    M = np.triu(M) + np.triu(M, 1).T
    C = pin.computeCoriolisMatrix(model, data, qp, qd).copy()
    G = pin.computeGeneralizedGravity(model, data, qp).copy()
    pin.framesForwardKinematics(model, data, qp)
    p = data.oMf[fid].translation.copy()
    J = pin.computeFrameJacobian(model, data, qp, fid, pin.LOCAL_WORLD_ALIGNED)[:3].copy()
    return M, C, G, p, J


def _random_states(n: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(-math.pi, math.pi, n), rng.uniform(-3.0, 3.0, n)


def assert_matches_pinocchio(robot: UrdfRobot, count: int = 20, seed: int = 0) -> None:
    for q, qd in _random_states(robot.n, count, seed):
        M, C, G = robot.dynamics(q, qd)
        p, J = robot.end_effector(q)
        Mp, Cp, Gp, pp, Jp = pinocchio_terms(robot, q, qd)
        np.testing.assert_allclose(M, Mp, rtol=0, atol=TOL)
        np.testing.assert_allclose(C, Cp, rtol=0, atol=TOL)
        np.testing.assert_allclose(G, Gp, rtol=0, atol=TOL)
        np.testing.assert_allclose(p, pp, rtol=0, atol=TOL)
        np.testing.assert_allclose(J, Jp, rtol=0, atol=TOL)


# --- agreement with Pinocchio -------------------------------------------------------------
def test_panda_matches_pinocchio(panda):
    assert panda.n == 7 and panda.kind == KIND_TREE
    assert panda.ee_frame_name == "panda_hand_tcp"
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert_matches_pinocchio(panda)


def test_ur5_matches_pinocchio(ur5):
    assert ur5.n == 6 and ur5.ee_frame_name == "tool0"
    assert_matches_pinocchio(ur5)


def test_branching_tree_matches_pinocchio(write_urdf):
    robot = UrdfRobot.from_urdf(write_urdf(tree_urdf()), ee_frame="tool")
    assert robot.n == 7
    assert_matches_pinocchio(robot)
    # the two branches do not couple
    M, C, _ = robot.dynamics(*next(_random_states(7, 1, 3)))
    a = [robot.joint_names.index(nm) for nm in ("j2a", "j3a", "j4a")]
    b = [robot.joint_names.index(nm) for nm in ("j2b", "j3b", "j4b")]
    assert np.all(M[np.ix_(a, b)] == 0.0) and np.all(C[np.ix_(a, b)] == 0.0)
    assert np.all(C[np.ix_(b, a)] == 0.0)


def test_payload_mass_scale_and_other_frames_match_pinocchio(panda, ur5):
    path = panda.path
    heavy = UrdfRobot.from_urdf(path, ee_frame="panda_link7", locked_joints=PANDA_FINGERS,
                                payload=1.3, mass_scale=0.8)
    assert_matches_pinocchio(heavy, count=5, seed=1)
    q, qd = next(_random_states(7, 1, 2))
    assert not np.allclose(heavy.mass(q), panda.mass(q))
    # fingers locked open: a different hand inertia
    opened = UrdfRobot.from_urdf(path, locked_joints=PANDA_FINGERS,
                                 locked_positions={"panda_finger_joint1": 0.04,
                                                   "panda_finger_joint2": 0.04})
    assert_matches_pinocchio(opened, count=5, seed=3)
    assert not np.allclose(opened.mass(q), panda.mass(q), rtol=0, atol=1e-12)
    # an end-effector frame named after a joint, and a frame on the fixed base
    wrist = UrdfRobot.from_urdf(ur5.path, ee_frame="wrist_2_joint", payload=0.5)
    assert_matches_pinocchio(wrist, count=5, seed=4)
    base = UrdfRobot.from_urdf(ur5.path, ee_frame="base_link")
    p, J = base.end_effector(q[:6])
    assert np.all(J == 0.0)
    assert_matches_pinocchio(base, count=2, seed=5)


def test_robot_all_equals_separate_kernels(panda):
    n = panda.n
    M, C, G = np.empty((n, n)), np.empty((n, n)), np.empty(n)
    p, J = np.empty(3), np.empty((3, n))
    for q, qd in _random_states(n, 5, 6):
        robot_all(panda.kind, panda.iparams, panda.fparams, q, qd, M, C, G, p, J)
        M1, C1, G1 = panda.dynamics(q, qd)
        p1, J1 = panda.end_effector(q)
        for a, b in ((M, M1), (C, C1), (G, G1), (p, p1), (J, J1)):
            np.testing.assert_array_equal(a, b)


# --- structure of C: skew symmetry and the Christoffel symbols -------------------------------
def _dM_dq(robot, q, h=1e-6):
    """dM/dq_k by central differences, shape (n, n, n) with the derivative index last."""
    n = robot.n
    out = np.empty((n, n, n))
    for k in range(n):
        dq = np.zeros(n)
        dq[k] = h
        out[:, :, k] = (robot.mass(q + dq) - robot.mass(q - dq)) / (2 * h)
    return out


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_mdot_minus_2c_is_skew(name, request):
    robot = request.getfixturevalue(name)
    for q, qd in _random_states(robot.n, 5, 7):
        h = 1e-6
        Mdot = (robot.mass(q + h * qd) - robot.mass(q - h * qd)) / (2 * h)
        N = Mdot - 2.0 * robot.coriolis(q, qd)
        scale = np.abs(Mdot).max()
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-7 * scale)
        np.testing.assert_allclose(Mdot, robot.coriolis(q, qd) + robot.coriolis(q, qd).T,
                                   rtol=0, atol=1e-7 * scale)


def test_c_is_the_christoffel_form(panda):
    for q, qd in _random_states(panda.n, 3, 8):
        dM = _dM_dq(panda, q)  # dM[i, j, k] = dM_ij / dq_k; C_ij = sum_k gamma_ijk qd_k
        gamma = 0.5 * (dM + dM.transpose(0, 2, 1) - dM.transpose(2, 0, 1))
        C_fd = np.einsum("ijk,k->ij", gamma, qd)
        np.testing.assert_allclose(panda.coriolis(q, qd), C_fd, rtol=0,
                                   atol=1e-7 * np.abs(C_fd).max())


# --- the paper's arm as a URDF ------------------------------------------------------------
@pytest.mark.parametrize("payload, scale", [(0.0, 1.0), (0.25, 1.0), (0.0, 1.4)])
def test_arm3_urdf_matches_closed_form(write_urdf, payload, scale):
    robot = UrdfRobot.from_urdf(write_urdf(arm3_urdf()), payload=payload, mass_scale=scale)
    arm = Arm3(payload=payload, mass_scale=(scale, scale, scale))
    assert robot.n == 3 and robot.ee_frame_name == "ee"
    for q, qd in _random_states(3, 20, 9):
        for a, b in zip(robot.dynamics(q, qd), arm.dynamics(q, qd), strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        for a, b in zip(robot.end_effector(q), arm.end_effector(q), strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
    assert_matches_pinocchio(robot, count=5, seed=10)  # continuous joint: (cos, sin) in Pinocchio


# --- the model object -----------------------------------------------------------------------
def test_model_is_immutable_and_serialisable(panda):
    assert not panda.fparams.flags.writeable
    ip = panda.iparams
    ip[0] = 99  # a copy: the model is unaffected
    assert panda.n == 7
    with pytest.raises(AttributeError):
        panda.payload = 1.0
    d = panda.to_dict()
    # a file of example-robot-data is named inside the package: the description is portable
    assert d == {"type": "urdf", "example_robot_data": "panda_description/urdf/panda.urdf",
                 "ee_frame": "panda_hand_tcp",
                 "locked_joints": list(PANDA_FINGERS), "locked_positions": None,
                 "payload": 0.0, "mass_scale": 1.0}
    again = UrdfRobot.from_dict(d)
    np.testing.assert_array_equal(again.fparams, panda.fparams)
    np.testing.assert_array_equal(again.iparams, panda.iparams)
    clone = pickle.loads(pickle.dumps(panda))
    assert clone == panda
    np.testing.assert_array_equal(clone.fparams, panda.fparams)


def test_the_compiled_loop_runs_a_urdf_robot(ur5):
    """One loop for every robot: a short closed-loop run of the UR5 through the simulator."""
    from ftoc import Scenario, SimConfig, simulate
    from ftoc.controllers import FBCST
    from ftoc.funnel import Funnel
    from ftoc.plant import Plant
    from ftoc.reference import Reference

    q0 = (0.0, -1.2, 1.0, -0.5, 0.3, 0.0)
    sc = Scenario(robot=ur5, plant=Plant(robot=UrdfRobot.from_urdf(ur5.path, payload=0.2)),
                  reference=Reference.sines(offset=q0, amplitude=[0.1] * 6, frequency_hz=0.5),
                  funnel=Funnel.paper(), controller=FBCST(K10=20.0, K11=40.0),
                  q0=q0, qd0=(0.0,) * 6, sim=SimConfig(duration=0.2, dt=1e-4))
    res = simulate(sc)
    assert res.ok
    assert np.all(np.asarray(res.metrics["rms"]) < 0.05)


# --- errors -------------------------------------------------------------------------------
def test_missing_file(tmp_path):
    path = tmp_path / "nope.urdf"
    with pytest.raises(FileNotFoundError, match="nope.urdf"):
        UrdfRobot.from_urdf(path)
    with pytest.raises(FileNotFoundError, match="no_such_robot"):
        example_robot_data_path("no_such_robot/urdf/x.urdf")


@pytest.mark.parametrize("text", ["this is not xml <robot", "<robot name='x'><link></robot>",
                                  "<?xml version='1.0'?><notarobot/>"])
def test_malformed_urdf(write_urdf, text):
    path = write_urdf(text, "bad.urdf")
    with pytest.raises(ValueError, match="bad.urdf"):
        UrdfRobot.from_urdf(path)


def test_unknown_frame_and_locked_joint(write_urdf):
    path = write_urdf(arm3_urdf())
    with pytest.raises(ValueError, match="end-effector frame 'hand'"):
        UrdfRobot.from_urdf(path, ee_frame="hand")
    with pytest.raises(ValueError, match="locked joint 'finger'"):
        UrdfRobot.from_urdf(path, locked_joints=("finger",))
    with pytest.raises(ValueError, match="locked_positions"):
        UrdfRobot.from_urdf(path, locked_joints=("joint3",), locked_positions=(0.1, 0.2))
    with pytest.raises(ValueError, match="locked_joints"):
        UrdfRobot.from_urdf(path, locked_joints="joint3")
    locked = UrdfRobot.from_urdf(path, locked_joints=("joint3",), locked_positions=(0.3,))
    assert locked.n == 2 and locked.joint_names == ("joint1", "joint2")
    assert_matches_pinocchio(locked, count=3, seed=11)


@pytest.mark.parametrize("kind, short", [("floating", "FreeFlyer"), ("planar", "Planar")])
def test_unsupported_joint_type(write_urdf, kind, short):
    text = _urdf("odd", "".join([
        _link("base"),
        _joint("j1", "revolute", "base", "l1"),
        _link("l1", 1.0, (0.1, 0.0, 0.0), (0.01, 0.01, 0.01, 0, 0, 0)),
        _joint("weird", kind, "l1", "l2"),
        _link("l2", 1.0, (0.1, 0.0, 0.0), (0.01, 0.01, 0.01, 0, 0, 0)),
    ]))
    path = write_urdf(text)
    with pytest.raises(ValueError, match=rf"'weird'.*{short}"):
        UrdfRobot.from_urdf(path)
    # locking it removes it
    robot = UrdfRobot.from_urdf(path, locked_joints=("weird",))
    assert robot.n == 1


@pytest.mark.parametrize("kw, match", [({"payload": -1.0}, "payload"),
                                       ({"payload": math.nan}, "payload"),
                                       ({"mass_scale": 0.0}, "mass_scale"),
                                       ({"mass_scale": math.inf}, "mass_scale")])
def test_invalid_knobs(write_urdf, kw, match):
    with pytest.raises(ValueError, match=match):
        UrdfRobot.from_urdf(write_urdf(arm3_urdf()), **kw)


def test_nominal_and_true_models_with_different_joint_counts_are_refused(panda, ur5):
    from ftoc import Scenario, SimConfig, simulate
    from ftoc.controllers import FBCST
    from ftoc.funnel import ExponentialBound, Funnel
    from ftoc.plant import Plant
    from ftoc.reference import Reference

    sc = Scenario(robot=panda, plant=Plant(robot=ur5),
                  reference=Reference.sines(offset=np.zeros(7), amplitude=0.1, frequency_hz=0.5),
                  funnel=Funnel.exponential(ExponentialBound(0.5, 0.01, 1.0)),
                  controller=FBCST(K10=15.0, K11=30.0), q0=tuple(np.zeros(7)),
                  sim=SimConfig(duration=0.01, dt=1e-3, rms_window=(0.0, None)))
    with pytest.raises(ValueError, match="nominal robot has 7 joints, the plant's true robot 6"):
        simulate(sc)
