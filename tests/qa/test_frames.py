"""SE(3) frames: validation and transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.errors import InvalidInput
from services.qa.frames import (
    make_transform,
    matrix_to_rpy,
    quaternion_to_matrix,
    rpy_to_matrix,
    transform_pose,
    transform_position,
)


def test_quaternion_and_matrix_agree():
    s = math.sqrt(0.5)
    r_q = quaternion_to_matrix([0.0, 0.0, s, s])  # +90° about z
    assert np.allclose(r_q, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    t = make_transform([0.0, 0.0, s, s], [1.0, 2.0, 3.0])
    assert transform_position(t, [10.0, 0.0, 0.0]) == [1.0, 12.0, 3.0]
    assert np.allclose(t.inverse().apply(t.apply([4.0, 5.0, 6.0])), [4.0, 5.0, 6.0])


def test_a_quaternion_of_any_scale_is_the_same_rotation():
    # the norm of [0, 0, 1e200, 1e200] overflows: dividing by it gave zeros, i.e. the identity
    want = quaternion_to_matrix([0.0, 0.0, 1.0, 1.0])  # +90° about z
    assert np.allclose(quaternion_to_matrix([0.0, 0.0, 1e200, 1e200]), want, atol=1e-12)
    assert not np.allclose(want, np.eye(3))


def test_pose_orientation_composes():
    t = make_transform([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [0, 0, 0])
    pose = transform_pose(t, [1, 0, 0, 0.0, 0.0, 0.2])
    assert pose[:3] == [0.0, 1.0, 0.0]
    assert pose[5] == pytest.approx(0.2 + math.pi / 2)
    r = rpy_to_matrix(0.1, -0.3, 2.0)
    assert np.allclose(matrix_to_rpy(r), (0.1, -0.3, 2.0))


@pytest.mark.parametrize(
    ("rotation", "translation", "field"),
    [
        ([[1, 0, 0], [0, 1, 0], [0, 0, -1]], [0, 0, 0], "rotation"),  # reflection
        ([[2, 0, 0], [0, 1, 0], [0, 0, 1]], [0, 0, 0], "rotation"),  # not orthonormal
        ([0, 0, 0, 0], [0, 0, 0], "rotation"),
        ([1, 0], [0, 0, 0], "rotation"),
        ([0, 0, 0, 1], [0, float("nan"), 0], "translation"),
        ([0, 0, 0, 1], [0, 0], "translation"),
    ],
)
def test_bad_transforms_name_the_field(rotation, translation, field):
    with pytest.raises(InvalidInput, match=field):
        make_transform(rotation, translation)
