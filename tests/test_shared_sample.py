"""The conventions check on real DexGraspNet data (skipped without ../shared).

Validated grasps must touch their object with several links and barely penetrate it.
With a wrong Euler order, root frame or scale the hands float centimetres away, and
this test fails (the second test shows that it can).
"""
import dataclasses

import pytest
import torch

from dgtr.data.dexgraspnet import DexGraspNetDataset
from dgtr.data.inspection import penetration_and_contacts
from dgtr.geometry.rotations import matrix_to_euler_xyz
from scipy.spatial.transform import Rotation

CODES = ["core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03", "ddg-gd_banana_poisson_002",
         "mujoco-Ecoforms_Plant_Plate_S11Turquoise", "sem-Bottle-437678d4bc6be981c8724d5673a063a6",
         "sem-Camera-7bff4fd4dc53de7496dece3f86cb5dd5"]


@pytest.fixture(scope="module")
def loaded(shared_sample):
    ds = DexGraspNetDataset(shared_sample)
    return {c: (ds.grasps(c), ds.load_object(c)) for c in CODES}


@pytest.mark.shared
@pytest.mark.parametrize("code", CODES)
def test_validated_grasps_touch_without_penetrating(loaded, hand32, code):
    grasps, obj = loaded[code]
    pts, _ = obj.surface_points(4096)
    pen, links = penetration_and_contacts(hand32, grasps, pts)
    assert pen.median().item() * 1000 <= 1.5
    assert links.float().median().item() >= 6


@pytest.mark.shared
def test_wrong_euler_order_is_caught(loaded, hand32):
    grasps, obj = loaded[CODES[0]]
    e = matrix_to_euler_xyz(grasps.rotation.double()).numpy()
    wrong = torch.as_tensor(Rotation.from_euler("XYZ", e).as_matrix(), dtype=torch.float32)  # intrinsic
    pts, _ = obj.surface_points(4096)
    _, links = penetration_and_contacts(hand32, dataclasses.replace(grasps, rotation=wrong), pts)
    assert links.float().median().item() < 6


@pytest.mark.shared
def test_reader_sees_the_whole_sample(shared_sample):
    ds = DexGraspNetDataset(shared_sample)
    assert ds.codes == CODES
    assert sum(len(ds.grasps(c)) for c in CODES) == 1141
