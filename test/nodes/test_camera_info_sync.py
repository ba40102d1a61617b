"""Images matched with their CameraInfo by stamp (nodes/camera_info_sync.py), no ROS."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from msg_adapters.camera_info import Intrinsics
from stent_instantiation.nodes.camera_info_sync import CameraInfoSync

A = Intrinsics(1500.0, 1500.0, 255.5, 255.5, 512, 512)
B = Intrinsics(1650.0, 1650.0, 270.0, 245.0, 512, 512)


def _image(sec: int, nanosec: int = 0) -> SimpleNamespace:
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)))


def test_an_info_that_comes_first_is_kept_for_its_image() -> None:
    sync = CameraInfoSync(kept_infos=2)
    assert sync.add_info((1, 0), A, 0.0).released is None
    sync.add_info((2, 0), B, 0.0)
    assert sync.info((1, 0)) == A and sync.info((2, 0)) == B
    sync.add_info((3, 0), A, 0.0)  # the oldest goes
    assert sync.info((1, 0)) is None and sync.info((3, 0)) == A


def test_a_held_image_is_released_by_its_info_and_only_by_its_own() -> None:
    sync = CameraInfoSync()
    image = _image(5, 7)
    assert sync.hold((5, 7), image, 0.1, now=10.0) == []
    assert sync.pending == 1
    other = sync.add_info((5, 8), A, 10.01)
    assert other.released is None and other.late_by_s is None and sync.pending == 1
    arrival = sync.add_info((5, 7), B, 10.02)
    assert arrival.released is not None and arrival.released.msg is image
    assert arrival.released.held_at == 10.0 and arrival.late_by_s is None
    assert sync.pending == 0 and sync.info((5, 7)) == B


def test_held_images_expire_at_their_deadline_oldest_first() -> None:
    sync = CameraInfoSync()
    first, second = _image(1), _image(2)
    sync.hold((1, 0), first, 0.1, now=0.0)
    sync.hold((2, 0), second, 0.1, now=0.05)
    assert sync.expired(0.099) == []
    assert [h.msg for h in sync.expired(0.1)] == [first]
    assert [h.msg for h in sync.expired(1.0)] == [second]
    assert sync.pending == 0 and sync.expired(2.0) == []


def test_holding_more_than_max_pending_pushes_the_oldest_on() -> None:
    sync = CameraInfoSync(max_pending=2)
    images = [_image(k) for k in range(4)]
    assert sync.hold((0, 0), images[0], 1.0, 0.0) == []
    assert sync.hold((1, 0), images[1], 1.0, 0.0) == []
    assert [h.msg for h in sync.hold((2, 0), images[2], 1.0, 0.0)] == [images[0]]
    assert sync.pending == 2
    again = _image(2)  # the same stamp again: the one held before goes on
    assert [h.msg for h in sync.hold((2, 0), again, 1.0, 0.0)] == [images[2]]
    assert [h.msg for h in sync.take_all()] == [images[1], again]
    assert sync.pending == 0


def test_an_info_after_its_frame_went_on_is_late_by_the_time_since_the_image() -> None:
    sync = CameraInfoSync(kept_gone=2)
    sync.went_without((1, 0), image_at=3.0)
    arrival = sync.add_info((1, 0), A, 3.25)
    assert arrival.released is None and arrival.late_by_s == pytest.approx(0.25)
    assert sync.add_info((1, 0), A, 3.5).late_by_s is None  # counted once
    for k in range(2, 5):
        sync.went_without((k, 0), image_at=0.0)
    assert sync.add_info((2, 0), A, 1.0).late_by_s is None  # forgotten (kept_gone = 2)
    assert sync.add_info((4, 0), A, 1.0).late_by_s == pytest.approx(1.0)
    sync.hold((9, 0), _image(9), 1.0, 0.0)
    sync.clear()
    assert sync.pending == 0 and sync.info((4, 0)) is None


def test_bounds_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_pending = 0"):
        CameraInfoSync(max_pending=0)
