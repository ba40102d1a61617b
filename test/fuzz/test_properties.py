"""Property-based tests (hypothesis) of the image validator and the per-frame API.

Whatever they are given, ``fluoro_ingest.ingest_image`` returns a finite float32 frame of
the message's size or raises ``FrameRejectedError``, and ``Instantiator.solve`` raises a
documented error (``StentInstantiationError``) or returns an instantiation whose every
published (``ok`` / ``ambiguous``) segment lies between the focal spot and the detector.
Examples are bounded and derandomised, so the run is the same every time and fast in CI.
(The JSON and YAML loaders have theirs in ``test/io``.)
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from stent_instantiation import Instantiator
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose.status import SegmentStatus

rclpy = pytest.importorskip("rclpy")
from sensor_msgs.msg import Image  # noqa: E402

from stent_instantiation.nodes.fluoro_ingest import ingest_image  # noqa: E402
from stent_instantiation.nodes.pipeline_node import FrameRejectedError  # noqa: E402

PROPERTY_SETTINGS = settings(
    max_examples=80,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
ENCODINGS = st.sampled_from(["mono8", "mono16", "16UC1", "32FC1", "rgb8", "64FC1", "", "MONO8"])


@st.composite
def image_messages(draw: st.DrawFn) -> Image:
    """Image messages whose fields need not agree with each other or with the data."""
    msg = Image()
    msg.encoding = draw(ENCODINGS)
    msg.height = draw(st.integers(0, 40))
    msg.width = draw(st.integers(0, 40))
    msg.is_bigendian = draw(st.integers(0, 1))
    bpp = {"mono8": 1, "mono16": 2, "16UC1": 2, "32FC1": 4}.get(msg.encoding, 3)
    msg.step = draw(st.one_of(st.just(msg.width * bpp), st.integers(0, 200)))
    size = draw(st.one_of(st.just(msg.step * msg.height), st.integers(0, 8000)))
    if msg.encoding == "32FC1" and draw(st.booleans()):
        values = draw(
            hnp.arrays(np.float32, size // 4, elements=st.floats(width=32, allow_nan=True))
        )
        data = values.tobytes()
    else:
        data = draw(st.binary(min_size=size, max_size=size))
    msg.data = data
    return msg


@PROPERTY_SETTINGS
@given(msg=image_messages(), expect=st.booleans(), polarity=st.sampled_from(["bright", "dark"]))
def test_ingest_returns_a_finite_frame_or_rejects_it(msg: Image, expect: bool, polarity) -> None:
    expected = (msg.width, msg.height) if expect else None
    try:
        frame = ingest_image(msg, expected, 1e-6, polarity)
    except FrameRejectedError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert frame.dtype == np.float32
    assert frame.shape == (msg.height, msg.width)
    assert np.all(np.isfinite(frame))


COORD = st.one_of(
    st.floats(-2000.0, 2500.0), st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -0.5, 511.5])
)


@st.composite
def marker_sets(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``(uv, known, scores)``: centres anywhere (clusters and duplicates too)."""
    n = draw(st.integers(0, 60))
    if draw(st.booleans()):  # a cluster around one point
        centre = np.array([draw(st.floats(0, 511)), draw(st.floats(0, 511))])
        spread = draw(st.floats(0.0, 40.0))
        offsets = draw(hnp.arrays(np.float64, (n, 2), elements=st.floats(-1.0, 1.0)))
        uv = centre + spread * offsets
    else:
        uv = draw(hnp.arrays(np.float64, (n, 2), elements=COORD))
    known = None
    if n and draw(st.booleans()):
        known = draw(hnp.arrays(np.int64, (n, 2), elements=st.integers(-1, 6)))
    scores = None
    if n and draw(st.booleans()):
        scores = draw(hnp.arrays(np.float64, (n,), elements=st.floats(0.0, 1.0)))
    return uv, known, scores


@pytest.fixture(scope="module")
def solver(design, carm) -> Instantiator:
    return Instantiator(design, carm)


@PROPERTY_SETTINGS
@given(case=marker_sets())
def test_solve_raises_documented_errors_or_gives_plausible_segments(solver, case) -> None:
    uv, known, scores = case
    try:
        result = solver.solve(uv, known=known, scores=scores)
    except StentInstantiationError:
        return
    sid = solver.carm.source_to_detector_mm
    for seg in result.segments:
        if seg.status in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS):
            z = seg.markers_mm[:, 2]  # source frame: depth along the central ray
            assert np.all(np.isfinite(seg.markers_mm))
            assert np.all((z > 0) & (z < sid)), (seg.index, z)
