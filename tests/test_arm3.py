"""The closed-form 3-DOF arm against Pinocchio and against the structure of Lagrangian dynamics.

The Pinocchio oracle is a URDF of the same arm written here from the geometry of
``shared/paper/notes.md`` (not from ftoc's constants): joint 1 a yaw about z at the base,
joints 2 and 3 about parallel horizontal axes (axis -y, so that a positive angle raises link
x towards +z), point masses as zero-inertia bodies at the distal end of each link, slender
rods as uniform rods (no inertia about their own axis), the payload on a fixed tip link.
"""

import math

import numpy as np
import pytest

from ftoc.robots import Arm3

pin = pytest.importorskip("pinocchio")

N_CONFIGS = 20
TOL = 1e-10


def _inertial(mass: float, length: float, along: str, model: str) -> str:
    """URDF <inertial> of a link of ``length`` along its local ``along`` axis ("x" or "z")."""
    d = length if model == "point" else length / 2.0
    xyz = f"0 0 {d!r}" if along == "z" else f"{d!r} 0 0"
    k = 0.0 if model == "point" else mass * length**2 / 12.0
    # slender rod: zero inertia about its own axis, m l^2 / 12 about the two others
    ixx, iyy, izz = (k, k, 0.0) if along == "z" else (0.0, k, k)
    return (f'<inertial><origin xyz="{xyz}" rpy="0 0 0"/><mass value="{mass!r}"/>'
            f'<inertia ixx="{ixx!r}" iyy="{iyy!r}" izz="{izz!r}" ixy="0" ixz="0" iyz="0"/>'
            f"</inertial>")


def arm_urdf(lengths, masses, model: str, payload: float) -> str:
    l1, l2, l3 = lengths
    m1, m2, m3 = masses
    lim = '<limit lower="-100" upper="100" effort="1" velocity="1"/>'
    tip = ""
    if payload > 0:
        tip = (f'<inertial><origin xyz="0 0 0"/><mass value="{payload!r}"/>'
               '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>')
    return f"""<?xml version="1.0"?>
<robot name="arm3">
  <link name="base"/>
  <link name="link1">{_inertial(m1, l1, "z", model)}</link>
  <link name="link2">{_inertial(m2, l2, "x", model)}</link>
  <link name="link3">{_inertial(m3, l3, "x", model)}</link>
  <link name="tip">{tip}</link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/>{lim}</joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 {l1!r}"/><axis xyz="0 -1 0"/>{lim}</joint>
  <joint name="j3" type="revolute"><parent link="link2"/><child link="link3"/>
    <origin xyz="{l2!r} 0 0"/><axis xyz="0 -1 0"/>{lim}</joint>
  <joint name="jtip" type="fixed"><parent link="link3"/><child link="tip"/>
    <origin xyz="{l3!r} 0 0"/></joint>
</robot>
"""


CASES = {
    "point": dict(),
    "rod": dict(mass_model="rod"),
    "point+payload": dict(payload=0.3),
    "rod+payload": dict(mass_model="rod", payload=0.25),
    "custom-point": dict(lengths=(0.15, 0.42, 0.33), masses=(0.7, 1.3, 0.4), g=9.7,
                         mass_scale=(1.0, 0.8, 1.25), payload=0.1),
    "custom-rod": dict(lengths=(0.15, 0.42, 0.33), masses=(0.7, 1.3, 0.4), g=9.7,
                       mass_scale=(1.0, 0.8, 1.25), payload=0.1, mass_model="rod"),
}


def _configs(seed=0, n=N_CONFIGS):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-math.pi, math.pi, 3), rng.uniform(-5.0, 5.0, 3)) for _ in range(n)]


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    kw = CASES[request.param]
    arm = Arm3(**kw)
    masses = [m * s for m, s in zip(arm.masses, arm.mass_scale, strict=True)]
    model = pin.buildModelFromXML(arm_urdf(arm.lengths, masses, arm.mass_model, arm.payload))
    model.gravity.linear = np.array([0.0, 0.0, -arm.g])
    return arm, model


def test_against_pinocchio(case):
    arm, model = case
    data = model.createData()
    tip = model.getFrameId("tip")
    assert model.nq == model.nv == 3
    for q, qd in _configs():
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, qd)
        G = pin.computeGeneralizedGravity(model, data, q)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        p = data.oMf[tip].translation.copy()
        J = pin.computeFrameJacobian(model, data, q, tip, pin.LOCAL_WORLD_ALIGNED)[:3]
        # Pinocchio's own consistency: RNEA = M qdd + C qd + G
        qdd = np.array([0.3, -1.2, 2.1])
        np.testing.assert_allclose(pin.rnea(model, data, q, qd, qdd), M @ qdd + C @ qd + G,
                                   atol=1e-12)

        Ma, Ca, Ga = arm.dynamics(q, qd)
        pa, Ja = arm.end_effector(q)
        np.testing.assert_allclose(Ma, M, rtol=0, atol=TOL, err_msg=f"M at q={q}")
        np.testing.assert_allclose(Ca, C, rtol=0, atol=TOL, err_msg=f"C at q={q}, qd={qd}")
        np.testing.assert_allclose(Ga, G, rtol=0, atol=TOL, err_msg=f"G at q={q}")
        np.testing.assert_allclose(pa, p, rtol=0, atol=TOL, err_msg=f"p at q={q}")
        np.testing.assert_allclose(Ja, J, rtol=0, atol=TOL, err_msg=f"J at q={q}")
        # the single-purpose accessors agree with dynamics()
        np.testing.assert_array_equal(arm.mass(q), Ma)
        np.testing.assert_array_equal(arm.coriolis(q, qd), Ca)
        np.testing.assert_array_equal(arm.gravity(q), Ga)
        np.testing.assert_array_equal(arm.ee_position(q), pa)
        np.testing.assert_array_equal(arm.ee_jacobian(q), Ja)


def test_end_effector_formula_and_jacobian_fd():
    """p from the documented formula; J = dp/dq by central differences."""
    arm = Arm3(lengths=(0.12, 0.47, 0.23))
    l1, l2, l3 = arm.lengths
    for q, _ in _configs(seed=1):
        r = l2 * math.cos(q[1]) + l3 * math.cos(q[1] + q[2])
        p_ref = [r * math.cos(q[0]), r * math.sin(q[0]),
                 l1 + l2 * math.sin(q[1]) + l3 * math.sin(q[1] + q[2])]
        p, J = arm.end_effector(q)
        np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-14)
        h = 1e-6
        Jfd = np.column_stack([(arm.ee_position(q + h * e) - arm.ee_position(q - h * e)) / (2 * h)
                               for e in np.eye(3)])
        np.testing.assert_allclose(J, Jfd, rtol=0, atol=1e-9)
    # two postures by hand
    np.testing.assert_allclose(arm.ee_position([0.0, 0.0, 0.0]), [l2 + l3, 0.0, l1], atol=1e-15)
    np.testing.assert_allclose(arm.ee_position([math.pi / 2, math.pi / 2, 0.0]),
                               [0.0, 0.0, l1 + l2 + l3], atol=1e-15)


@pytest.mark.parametrize("name", list(CASES))
def test_mass_matrix_symmetric_positive_definite(name):
    arm = Arm3(**CASES[name])
    for q, _ in _configs(seed=2):
        M = arm.mass(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0, f"M not positive definite at q={q}"


@pytest.mark.parametrize("name", list(CASES))
def test_skew_symmetry_of_mdot_minus_2c(name):
    """Property 1: N = dM/dt - 2C is skew-symmetric, dM/dt = sum_i dM/dq_i qd_i."""
    arm = Arm3(**CASES[name])
    h = 1e-6
    for q, qd in _configs(seed=3):
        Mdot = (arm.mass(q + h * qd) - arm.mass(q - h * qd)) / (2 * h)
        Nm = Mdot - 2.0 * arm.coriolis(q, qd)
        np.testing.assert_allclose(Nm + Nm.T, 0.0, atol=1e-8)
        # and C is not skew itself (the check above is not vacuous): Mdot = C + C^T
        C = arm.coriolis(q, qd)
        np.testing.assert_allclose(C + C.T, Mdot, atol=1e-8)


@pytest.mark.parametrize("name", list(CASES))
def test_coriolis_vanishes_at_rest(name):
    arm = Arm3(**CASES[name])
    for q, _ in _configs(seed=4):
        np.testing.assert_array_equal(arm.coriolis(q, np.zeros(3)), np.zeros((3, 3)))


def _potential(arm: Arm3, q) -> float:
    """Gravitational potential energy, written from the geometry (independent of ftoc)."""
    l1, l2, l3 = arm.lengths
    m1, m2, m3 = (m * s for m, s in zip(arm.masses, arm.mass_scale, strict=True))
    rod = arm.mass_model == "rod"
    d1, d2, d3 = (l1 / 2, l2 / 2, l3 / 2) if rod else (l1, l2, l3)
    s2, s23 = math.sin(q[1]), math.sin(q[1] + q[2])
    z1 = d1
    z2 = l1 + d2 * s2
    z3 = l1 + l2 * s2 + d3 * s23
    ztip = l1 + l2 * s2 + l3 * s23
    return arm.g * (m1 * z1 + m2 * z2 + m3 * z3 + arm.payload * ztip)


@pytest.mark.parametrize("name", list(CASES))
def test_gravity_is_gradient_of_potential(name):
    arm = Arm3(**CASES[name])
    h = 1e-6
    for q, _ in _configs(seed=5):
        grad = np.array([(_potential(arm, q + h * e) - _potential(arm, q - h * e)) / (2 * h)
                         for e in np.eye(3)])
        np.testing.assert_allclose(arm.gravity(q), grad, rtol=0, atol=1e-8)


def test_rod_and_point_models_differ():
    """The mass model is not ignored: joint 3's inertia c differs by the expected factor."""
    q = np.array([0.3, 0.4, 0.5])
    m3, l3 = 0.5, 0.2
    assert Arm3().mass(q)[2, 2] == pytest.approx(m3 * l3**2, rel=1e-14)
    assert Arm3(mass_model="rod").mass(q)[2, 2] == pytest.approx(m3 * l3**2 / 3, rel=1e-14)


@pytest.mark.parametrize("kwargs, word", [
    (dict(lengths=(0.1, 0.0, 0.2)), "lengths"),
    (dict(lengths=(0.1, -0.5, 0.2)), "lengths"),
    (dict(lengths=(math.nan, 0.5, 0.2)), "lengths"),
    (dict(lengths=(0.1, 0.5)), "lengths"),
    (dict(lengths=(0.1, 0.5, 0.2, 0.3)), "lengths"),
    (dict(masses=(0.5, 0.0, 0.5)), "masses"),
    (dict(masses=(0.5, 0.5, -1.0)), "masses"),
    (dict(masses=(0.5, 0.5)), "masses"),
    (dict(mass_scale=(1.0, 0.0, 1.0)), "mass_scale"),
    (dict(mass_model="beam"), "mass_model"),
    (dict(payload=-0.1), "payload"),
    (dict(payload=math.nan), "payload"),
    (dict(g=-9.81), "g"),
])
def test_validation_names_parameter(kwargs, word):
    with pytest.raises(ValueError, match=rf"\b{word}\b"):
        Arm3(**kwargs)


def test_bad_joint_vector_shape():
    arm = Arm3()
    with pytest.raises(ValueError, match="shape"):
        arm.dynamics(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        arm.end_effector(np.zeros(4))
