"""Rotation conversions, each checked against scipy's independent implementation."""
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dgtr.geometry import rotations as rot

from conftest import random_rotations


@pytest.fixture
def R():
    R = random_rotations(500, seed=1)
    # edge cases: identity, 180 degree turns, gimbal lock of the xyz Euler angles
    special = Rotation.from_rotvec([[0, 0, 0], [np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi],
                                    [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0]]).as_matrix()
    lock = Rotation.from_euler("xyz", [[0.3, np.pi / 2, 0.7], [0.3, -np.pi / 2, -1.1]]).as_matrix()
    return torch.cat([R, torch.as_tensor(special), torch.as_tensor(lock)])


def test_quaternion_matches_scipy(R):
    q = rot.matrix_to_quaternion(R)
    ref = Rotation.from_matrix(R.numpy()).as_quat()  # xyzw
    ref = np.concatenate([ref[:, 3:], ref[:, :3]], 1)
    ref *= np.where(ref[:, :1] < 0, -1, 1)
    # at w = 0 both signs are valid: compare up to sign
    err = np.minimum(np.abs(q.numpy() - ref).max(1), np.abs(q.numpy() + ref).max(1))
    assert err.max() < 1e-9
    assert torch.allclose(rot.quaternion_to_matrix(q), R, atol=1e-9)


def test_axis_angle_matches_scipy(R):
    aa = rot.matrix_to_axis_angle(R)
    assert torch.allclose(rot.axis_angle_to_matrix(aa), R, atol=1e-9)
    ref = torch.as_tensor(Rotation.from_rotvec(aa.numpy()).as_matrix())
    assert torch.allclose(ref, R, atol=1e-9)
    assert (aa.norm(dim=-1) <= np.pi + 1e-9).all()
    q = rot.axis_angle_to_quaternion(aa)
    assert torch.allclose(rot.quaternion_to_matrix(q), R, atol=1e-9)
    assert torch.allclose(rot.quaternion_to_axis_angle(q), aa, atol=1e-7) or \
        torch.allclose(rot.axis_angle_to_matrix(rot.quaternion_to_axis_angle(q)), R, atol=1e-9)


def test_small_angles_stable():
    aa = torch.tensor([[1e-12, 0, 0], [0, 1e-9, 1e-9], [0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    R = rot.axis_angle_to_matrix(aa)
    R.sum().backward()
    assert torch.isfinite(aa.grad).all()
    assert torch.allclose(R, torch.eye(3, dtype=torch.float64).expand(3, 3, 3), atol=1e-8)


def test_euler_is_dexgraspnet_static_xyz(R):
    e = rot.matrix_to_euler_xyz(R)
    assert torch.allclose(rot.euler_xyz_to_matrix(e), R, atol=1e-9)
    # scipy's lowercase 'xyz' is extrinsic (static axes): R = Rz Ry Rx, DexGraspNet's WRJR*
    e0 = torch.tensor([[1.491969713048372, 0.8010450318919802, 3.1083300956121893]], dtype=torch.float64)
    ref = Rotation.from_euler("xyz", e0.numpy()).as_matrix()
    assert np.abs(rot.euler_xyz_to_matrix(e0).numpy() - ref).max() < 1e-12
    # and it is not the intrinsic convention
    wrong = Rotation.from_euler("XYZ", e0.numpy()).as_matrix()
    assert np.abs(rot.euler_xyz_to_matrix(e0).numpy() - wrong).max() > 0.1


def test_rot6d_round_trip(R):
    d6 = rot.matrix_to_rot6d(R)
    assert d6.shape == (R.shape[0], 6)
    assert torch.allclose(rot.rot6d_to_matrix(d6), R, atol=1e-9)
    # Gram-Schmidt of a perturbed 6D still gives a rotation
    noisy = rot.rot6d_to_matrix(d6 + 0.1 * torch.randn_like(d6))
    eye = torch.eye(3, dtype=R.dtype)
    assert torch.allclose(noisy.transpose(1, 2) @ noisy, eye.expand_as(noisy), atol=1e-9)
    assert torch.allclose(torch.linalg.det(noisy), torch.ones(len(R), dtype=R.dtype), atol=1e-9)


def test_leading_dims_broadcast():
    R = random_rotations(24, seed=3).reshape(2, 3, 4, 3, 3)
    assert rot.matrix_to_quaternion(R).shape == (2, 3, 4, 4)
    assert rot.matrix_to_euler_xyz(R).shape == (2, 3, 4, 3)
    assert rot.matrix_to_rot6d(R).shape == (2, 3, 4, 6)
