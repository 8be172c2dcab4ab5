"""Forward kinematics, Jacobians and limits of the serial chains."""

from __future__ import annotations

import numpy as np
import pytest
from kmovel.core.kinematics import chain_by_name, iiwa14, irb1600, lwr4
from kmovel.errors import JointLimitError

CHAINS = [irb1600, lwr4, iiwa14]


def random_q(chain, rng, n=None):
    lo, hi = chain.limits[:, 0], chain.limits[:, 1]
    shape = (chain.n_joints,) if n is None else (n, chain.n_joints)
    return rng.uniform(lo, hi, size=shape)


def test_irb1600_check_values():
    c = irb1600()
    T0 = c.tool0(np.zeros(6))
    np.testing.assert_allclose(T0[:3, 3], [0.815, 0.0, 1.1865], atol=1e-8)
    # tool0 = flange rotated +90 deg about y: tool z along base +x, tool x along base -z
    np.testing.assert_allclose(T0[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T0[:3, 0], [0, 0, -1], atol=1e-12)
    T = c.tool0(np.radians([30, 20, -40, 10, 50, 60]))
    np.testing.assert_allclose(T[:3, 3] * 1000, [869.72, 512.12, 1317.71], atol=0.01)


def test_irb1600_numbers():
    c = irb1600()
    assert c.n_joints == 6
    np.testing.assert_allclose(
        np.degrees(c.limits),
        [[-180, 180], [-90, 120], [-245, 65], [-200, 200], [-115, 115], [-400, 400]],
    )
    np.testing.assert_allclose(np.degrees(c.max_speed), [180, 180, 185, 385, 400, 460])
    F = c.link_frames(np.zeros(6))
    assert F.shape == (8, 4, 4)
    # joint origins accumulate along the arm at q = 0
    np.testing.assert_allclose(F[2, :3, 3], [0.15, 0, 0.4865])
    np.testing.assert_allclose(F[3, :3, 3], [0.15, 0, 1.1865])
    np.testing.assert_allclose(F[6, :3, 3], [0.815, 0, 1.1865])


def test_dh_robots_stretched_height():
    # a = 0 and q = 0: every link stacks up along z; the flange height is sum(d)
    assert np.allclose(lwr4().tool0(np.zeros(7))[:3, 3], [0, 0, 1.1785])
    assert np.allclose(iiwa14().tool0(np.zeros(7))[:3, 3], [0, 0, 1.306])
    np.testing.assert_allclose(
        np.degrees(iiwa14().limits[:, 1]), [170, 120, 170, 120, 170, 120, 175]
    )
    np.testing.assert_allclose(np.degrees(lwr4().max_speed), [110, 110, 128, 128, 204, 184, 184])


def test_dh_elbow_bend():
    # LWR: joint 2 (axis along base -y after alpha1 = +90 deg) by +90 deg folds the arm
    # horizontal; the distance from the shoulder to the flange stays 0.868 m
    c = lwr4()
    q = np.zeros(7)
    q[1] = np.pi / 2
    p = c.tool0(q)[:3, 3]
    shoulder = np.array([0, 0, 0.3105])
    assert np.isclose(np.linalg.norm(p - shoulder), 0.400 + 0.390 + 0.078)
    assert np.isclose(p[2], 0.3105)


@pytest.mark.parametrize("factory", CHAINS)
def test_batched_matches_single(factory):
    c = factory()
    rng = np.random.default_rng(1)
    Q = random_q(c, rng, 20).reshape(4, 5, c.n_joints)
    F = c.link_frames(Q)
    assert F.shape == (4, 5, c.n_joints + 2, 4, 4)
    for idx in np.ndindex(4, 5):
        np.testing.assert_allclose(F[idx], c.link_frames(Q[idx]), atol=1e-14)
    # every frame is a proper rigid transform
    R = F[..., :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@pytest.mark.parametrize("factory", CHAINS)
def test_one_q_gives_the_batched_frames_and_jacobian_bit_for_bit(factory):
    """A single q takes its own path (one vectorised rotation per joint, the tool0 Jacobian's
    columns written out): the same bits, signs of zero and layout as the batched form."""
    c = factory()
    rng = np.random.default_rng(11)
    Q = np.concatenate([random_q(c, rng, 200), np.zeros((1, c.n_joints))])
    for q in Q:
        f1, j1 = c._frames_and_joints(q)
        fb, jb = c._frames_and_joints(q[None])
        assert np.array_equal(f1, fb[0]) and np.array_equal(j1, jb[0])
        assert np.array_equal(np.signbit(f1), np.signbit(fb[0]))
        frames, jac = c.link_frames_and_tool0_jacobian(q)
        ref = c.tool0_jacobian(q[None])[0]
        assert np.array_equal(frames, fb[0])
        assert np.array_equal(jac, ref) and np.array_equal(np.signbit(jac), np.signbit(ref))
        assert jac.shape == ref.shape and jac.strides == ref.strides
        for k in (c.n_joints, c.n_joints + 1):  # the frames every joint moves
            p = f1[k, :3, 3] + 0.1
            assert np.array_equal(c.jacobian(q, k, p), c.jacobian(q[None], k, p[None])[0])


@pytest.mark.parametrize("factory", CHAINS)
def test_jacobian_matches_finite_differences(factory):
    c = factory()
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(10):
        q = random_q(c, rng)
        k = int(rng.integers(1, c.n_joints + 2))
        F = c.link_frames(q)
        local = rng.normal(size=3) * 0.1
        point = F[k, :3, :3] @ local + F[k, :3, 3]
        J = c.jacobian(q, k, point)
        assert J.shape == (6, c.n_joints)
        for j in range(c.n_joints):
            dq = np.zeros(c.n_joints)
            dq[j] = h
            Fp, Fm = c.link_frames(q + dq)[k], c.link_frames(q - dq)[k]
            v = ((Fp[:3, :3] @ local + Fp[:3, 3]) - (Fm[:3, :3] @ local + Fm[:3, 3])) / (2 * h)
            # angular velocity from dR R^T
            W = (Fp[:3, :3] - Fm[:3, :3]) / (2 * h) @ F[k, :3, :3].T
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            np.testing.assert_allclose(J[:3, j], v, atol=1e-7)
            np.testing.assert_allclose(J[3:, j], w, atol=1e-7)
        # joints beyond the frame do not move it
        if k <= c.n_joints:
            assert np.all(J[:, k:] == 0)


def test_jacobian_of_base_is_zero_and_tool0_convenience():
    c = irb1600()
    q = np.radians([10, 20, -30, 40, 50, 60])
    assert np.all(c.jacobian(q, 0, [1.0, 0, 0]) == 0)
    T = c.tool0(q)
    np.testing.assert_allclose(c.tool0_jacobian(q), c.jacobian(q, 7, T[:3, 3]))
    # at q = 0 axis 1 moves tool0 along +y at 0.815 m/rad
    J0 = c.tool0_jacobian(np.zeros(6))
    np.testing.assert_allclose(J0[:3, 0], [0, 0.815, 0], atol=1e-12)


def test_batched_jacobian():
    c = iiwa14()
    rng = np.random.default_rng(3)
    Q = random_q(c, rng, 6)
    P = c.tool0(Q)[:, :3, 3]
    J = c.jacobian(Q, 8, P)
    assert J.shape == (6, 6, 7)
    for i in range(6):
        np.testing.assert_allclose(J[i], c.jacobian(Q[i], 8, P[i]))


def test_limits():
    c = irb1600()
    c.check_limits(np.radians([0, 120, -245, 0, 0, 400]))
    with pytest.raises(JointLimitError, match="axis 3"):
        c.check_limits(np.radians([0, 0, 70, 0, 0, 0]))
    with pytest.raises(JointLimitError, match="axis 5"):
        c.check_limits(np.radians([0, 0, 0, 0, -116, 0]))
    assert list(c.within_limits(np.radians([[0, 0, 0, 0, 0, 0], [0, -91, 0, 0, 0, 0]]))) == [
        True,
        False,
    ]


def test_bad_input():
    c = irb1600()
    with pytest.raises(ValueError, match=r"\(6,\)"):
        c.link_frames(np.zeros(7))
    with pytest.raises(ValueError, match="frame_index"):
        c.jacobian(np.zeros(6), 9, np.zeros(3))
    with pytest.raises(ValueError, match="unknown robot"):
        chain_by_name("ur5")
    assert chain_by_name("lwr4").n_joints == 7


# --- the shared ROS-Industrial description ---------------------------------------------------


def test_fk_matches_the_shared_urdf(irb1600_data):
    from kmovel.urdf import load_urdf

    robot = load_urdf(irb1600_data / "irb1600_8_145_macro.xacro")
    urdf_chain = robot.chain()
    ours = irb1600()
    assert urdf_chain.n_joints == 6
    assert urdf_chain.link_names == ours.link_names
    np.testing.assert_allclose(urdf_chain.limits, ours.limits, atol=1e-4)  # URDF rounds to 1e-4
    rng = np.random.default_rng(11)
    Q = random_q(ours, rng, 300)
    F_urdf, F_ours = urdf_chain.link_frames(Q), ours.link_frames(Q)
    assert np.abs(F_urdf[..., :3, 3] - F_ours[..., :3, 3]).max() < 1e-6  # metres
    assert np.abs(F_urdf[..., :3, :3] - F_ours[..., :3, :3]).max() < 1e-9
    # every link names its collision and visual mesh, found in the shared folder
    for link in robot.chain_links():
        for kind in ("collision", "visual"):
            (path, origin), *_ = robot.meshes(link, kind)
            assert path.is_file() and path.parent.name == kind and path.stem == link
            np.testing.assert_allclose(origin, np.eye(4))


def test_urdf_reader_on_a_plain_urdf(tmp_path):
    from kmovel.urdf import load_urdf

    (tmp_path / "arm.urdf").write_text(
        """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="flange"/><link name="tool0"/>
  <link name="side"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="2"/></joint>
  <joint name="side_mount" type="fixed"><parent link="base"/><child link="side"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1"/></joint>
  <joint name="f" type="fixed"><parent link="l2"/><child link="flange"/>
    <origin xyz="0.3 0 0"/></joint>
  <joint name="t" type="fixed"><parent link="flange"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/></joint>
</robot>"""
    )
    chain = load_urdf(tmp_path / "arm.urdf").chain()
    assert chain.n_joints == 2 and chain.joint_names == ("j1", "j2")
    np.testing.assert_allclose(chain.limits, [[-3, 3], [-1, 1]])
    np.testing.assert_allclose(chain.max_speed, [2, 1])
    T = chain.tool0(np.array([np.pi / 2, 0.0]))
    np.testing.assert_allclose(T[:3, 3], [0, 0.5, 0.5], atol=1e-12)
    # j2's axis is z of a frame rolled +90 deg about x: base -y at q1 = 0
    J = chain.tool0_jacobian(np.zeros(2))
    np.testing.assert_allclose(J[3:, 1], [0, -1, 0], atol=1e-12)


def test_xacro_expressions():
    from kmovel.urdf import substitute

    names = {"pi": np.pi, "prefix": "left_"}
    assert substitute("${prefix}link_1", names) == "left_link_1"
    assert float(substitute("-${pi/2}", names)) == pytest.approx(-np.pi / 2)
    assert float(substitute("${radians(90)}", names)) == pytest.approx(np.pi / 2)
    assert float(substitute("${2*pi - 1}", names)) == pytest.approx(2 * np.pi - 1)
    with pytest.raises(ValueError, match="unknown name"):
        substitute("${foo}", names)
    with pytest.raises(ValueError, match="unsupported"):
        substitute("${__import__('os')}", names)
