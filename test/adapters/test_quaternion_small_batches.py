"""The few-rotations path of ``rotation_to_quaternion`` (Python floats) is the batched one.

``msg_adapters.poses`` picks Shepperd's candidate row by row on Python floats for up to
``_SMALL_BATCH`` rotations (a frame's segment poses) and with numpy for more; both must
give the same quaternions bit for bit, and both the rotation's quaternion (checked
against scipy's, an independent implementation).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from msg_adapters import poses


def _rotations() -> np.ndarray:
    R = Rotation.random(3000, random_state=7).as_matrix()
    special = [
        np.eye(3),
        np.diag([1.0, -1.0, -1.0]),  # 180 deg turns: the x, y, z candidates
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0]),
        Rotation.from_rotvec([0.0, np.pi / 2, np.pi / 2]).as_matrix(),
        Rotation.from_rotvec([1e-12, 0.0, 0.0]).as_matrix(),
        Rotation.from_rotvec([0.0, 0.0, np.pi - 1e-9]).as_matrix(),
    ]
    return np.concatenate([np.array(special), R])


def test_the_float_candidates_are_the_batched_ones_bit_for_bit() -> None:
    R = _rotations()
    small = poses._quaternions_small(R)
    batched = poses._quaternions_batched(R)
    assert small.shape == batched.shape == (len(R), 4)
    assert np.array_equal(small.view(np.int64), batched.view(np.int64))


def test_small_and_large_batches_give_the_same_unit_quaternions() -> None:
    R = _rotations()
    whole = poses.rotation_to_quaternion(R)  # more than _SMALL_BATCH: the numpy path
    assert len(R) > poses._SMALL_BATCH
    for k in (1, 2, 5, poses._SMALL_BATCH):
        for start in range(0, 200, 13):
            part = poses.rotation_to_quaternion(R[start : start + k])
            np.testing.assert_array_equal(part, whole[start : start + k])
    ref = Rotation.from_matrix(R).as_quat()  # [x, y, z, w]
    ref *= np.where(ref[:, 3:] < 0, -1.0, 1.0)
    close = np.minimum(np.abs(whole - ref).max(1), np.abs(whole + ref).max(1))
    assert close.max() < 1e-12
    assert np.all(whole[:, 3] >= 0)
