import numpy as np
import pytest

from prune_eval.errors import PruneEvalError
from prune_eval.robot import FRAME_NAMES, Q_READY_RAD, TCP, URDF_PATH, load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _base():
    T = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [0.3, -1.1, 0.25]
    return T


def test_limits_come_from_the_urdf(robot):
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
    for j in range(7):
        info = pb.getJointInfo(body, j, physicsClientId=client)
        assert info[1].decode() == robot.joint_names[j]
        assert info[8] == pytest.approx(robot.q_lower_rad[j]) and info[9] == pytest.approx(robot.q_upper_rad[j])
        assert info[11] == pytest.approx(robot.qd_max_rad_s[j])
    pb.disconnect(client)
    assert robot.within_limits(Q_READY_RAD)[0]
    assert not robot.within_limits(robot.q_upper_rad + 0.01)[0]
    mid = (robot.q_lower_rad + robot.q_upper_rad) / 2
    q = np.stack([mid, robot.q_upper_rad + 0.01, np.where(np.arange(7) == 3, robot.q_lower_rad + 0.2, mid)])
    np.testing.assert_allclose(robot.limit_margin_rad(q), [np.min(robot.q_upper_rad - mid), -0.01, 0.2])


def test_fk_and_jacobian_match_pybullet(robot):
    import pybullet as pb

    T_world_base = _base()
    q = robot.sample(12, np.random.default_rng(1))
    frames = robot.fk(q, T_world_base)
    J = robot.jacobian(q, T_world_base)
    client = pb.connect(pb.DIRECT)
    from scipy.spatial.transform import Rotation

    body = pb.loadURDF(str(URDF_PATH), basePosition=T_world_base[:3, 3].tolist(),
                       baseOrientation=Rotation.from_matrix(T_world_base[:3, :3]).as_quat().tolist(),
                       useFixedBase=True, physicsClientId=client)
    for n in range(len(q)):
        for j in range(7):
            pb.resetJointState(body, j, q[n, j], physicsClientId=client)
        for link in range(len(FRAME_NAMES) - 1):
            state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
            np.testing.assert_allclose(frames[n, link + 1, :3, 3], state[4], atol=1e-6)
            R = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            np.testing.assert_allclose(frames[n, link + 1, :3, :3], R, atol=1e-6)
        lin, ang = pb.calculateJacobian(body, TCP - 1, [0, 0, 0], q[n].tolist(), [0.0] * 7, [0.0] * 7,
                                        physicsClientId=client)
        # PyBullet states a fixed-base robot's Jacobian in the base's axes
        R_base_world = T_world_base[:3, :3].T
        np.testing.assert_allclose(R_base_world @ J[n, :3], np.array(lin), atol=1e-6)
        np.testing.assert_allclose(R_base_world @ J[n, 3:], np.array(ang), atol=1e-6)
    pb.disconnect(client)


def test_fk_jacobian_and_manipulability_match_pinocchio(robot):
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromUrdf(str(URDF_PATH))
    data = model.createData()
    fid = model.getFrameId("pruner_tcp")
    q = robot.sample(20, np.random.default_rng(2))
    frames = robot.fk(q)
    J = robot.jacobian(q)
    m = robot.manipulability(q)
    for n in range(len(q)):
        pin.forwardKinematics(model, data, q[n])
        pin.updateFramePlacements(model, data)
        np.testing.assert_allclose(frames[n, TCP, :3, 3], data.oMf[fid].translation, atol=1e-6)
        np.testing.assert_allclose(frames[n, TCP, :3, :3], data.oMf[fid].rotation, atol=1e-6)
        Jp = pin.computeFrameJacobian(model, data, q[n], fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J[n], Jp, atol=1e-6)
        Jt = Jp[:3]
        assert m[n] == pytest.approx(np.sqrt(np.linalg.det(Jt @ Jt.T)), abs=1e-6)


def test_manipulability_does_not_depend_on_the_base_pose(robot):
    q = robot.sample(5, np.random.default_rng(3))
    np.testing.assert_allclose(robot.manipulability(q, _base()), robot.manipulability(q), atol=1e-12)


def test_tcp_sits_in_the_jaw(robot):
    T = robot.fk(Q_READY_RAD)[0]
    offset_pruner = np.linalg.inv(T[FRAME_NAMES.index("pruner")]) @ T[TCP]
    np.testing.assert_allclose(offset_pruner[:3, 3], [0, 0, 0.1525], atol=1e-12)


def test_bad_shapes_are_refused(robot):
    with pytest.raises(PruneEvalError, match=r"\(N, 7\)"):
        robot.fk(np.zeros((3, 6)))
    with pytest.raises(PruneEvalError, match="4x4"):
        robot.fk(np.zeros(7), np.eye(3))
