"""``stent/markers_2d`` with the detector's per-detection shape probabilities (issue #15)."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

import msg_adapters as ma
from msg_adapters.markers_2d import SHAPE_FIELD_PREFIX


def _detections(n: int = 6, k: int = 5, seed: int = 3) -> ma.MarkerDetections:
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.ones(k), size=n)
    return ma.MarkerDetections(rng.uniform(0, 511, (n, 2)), score=rng.random(n), shape_probs=p)


def test_shape_probs_round_trip_through_a_serialised_cloud() -> None:
    det = _detections()
    msg = ma.markers_to_cloud(det, 12, "xray_source")
    names = [f.name for f in msg.fields]
    assert names[:5] == ["u", "v", "segment", "type", "score"]
    assert names[5:] == [f"{SHAPE_FIELD_PREFIX}{j}" for j in range(5)]
    assert msg.point_step == 20 + 4 * 5 and msg.row_step == msg.point_step * len(det)
    back = ma.cloud_to_markers(deserialize_message(serialize_message(msg), PointCloud2))
    assert back.shape_probs is not None and back.shape_probs.shape == (6, 5)
    np.testing.assert_allclose(back.shape_probs, det.shape_probs, atol=1e-7)  # float32
    np.testing.assert_allclose(back.uv, det.uv, atol=1e-4)


def test_old_clouds_read_without_shape_probs() -> None:
    det = _detections()
    plain = ma.MarkerDetections(det.uv, score=det.score)
    msg = ma.markers_to_cloud(plain, 0)
    assert msg.point_step == 20  # the old layout, unchanged
    assert ma.cloud_to_markers(msg).shape_probs is None


def test_a_cloud_with_a_gap_in_the_shape_fields_reads_the_leading_ones() -> None:
    msg = ma.markers_to_cloud(_detections(k=3), 0)
    msg.fields = [f for f in msg.fields if f.name != f"{SHAPE_FIELD_PREFIX}1"]
    back = ma.cloud_to_markers(msg)
    assert back.shape_probs is not None and back.shape_probs.shape == (6, 1)


@pytest.mark.parametrize(
    ("probs", "match"),
    [
        (np.ones((5, 5)), r"shape_probs: expected shape \(6, K\)"),
        (np.full((6, 5), np.nan), "finite"),
        (np.ones((6, 17)), "at most 16"),
    ],
)
def test_bad_shape_probs_name_the_field(probs: np.ndarray, match: str) -> None:
    with pytest.raises(ma.PointCloudConversionError, match=match):
        ma.MarkerDetections(np.zeros((6, 2)), shape_probs=probs)
