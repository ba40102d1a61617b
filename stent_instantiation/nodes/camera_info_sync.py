"""Images matched with their ``CameraInfo`` by stamp, whichever of the two comes first.

image_transport's ``CameraPublisher`` (every standard camera driver) publishes the image
first and its ``CameraInfo`` just after, on another topic: an image whose info has not
arrived yet is *held* here, up to a deadline, and handed back when its info comes
(:meth:`CameraInfoSync.add_info`) or when the deadline passes
(:meth:`CameraInfoSync.expired`). Infos that come first are kept (the last
``kept_infos``) for the image of their stamp. At most ``max_pending`` images are held: a
further one pushes the oldest out at once (it goes on without its info). An info that
comes for a frame that already went on without one is *late*: ``add_info`` says how long
after its image it came, so the node can say so (the wait is too short).

Pure bookkeeping (no ROS): ``fluoro_ingest`` owns the timer and the publications.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from msg_adapters.camera_info import Intrinsics

#: A stamp as ``(sec, nanosec)``.
StampKey = tuple[int, int]


@dataclass(frozen=True)
class HeldImage:
    """An image waiting for its ``CameraInfo``.

    Attributes:
        key: its stamp.
        msg: the image message.
        held_at: ``time.monotonic()`` when it arrived (s).
        deadline: when it goes on without its info (s, same clock).
    """

    key: StampKey
    msg: Any
    held_at: float
    deadline: float


@dataclass(frozen=True)
class InfoArrival:
    """What a new ``CameraInfo`` did (:meth:`CameraInfoSync.add_info`).

    Attributes:
        released: the held image of its stamp, to process now with it; None: none held.
        late_by_s: for an info whose image already went on without it, how long after
            that image it came (s); None: not late.
    """

    released: HeldImage | None = None
    late_by_s: float | None = None


class CameraInfoSync:
    """The infos kept by stamp and the images held for theirs (module docstring).

    Args:
        kept_infos: infos kept for images still to come (the newest).
        max_pending: images held at once.
        kept_gone: stamps of frames that went on without an info, remembered to
            recognise a late info.
    """

    def __init__(self, kept_infos: int = 32, max_pending: int = 4, kept_gone: int = 32) -> None:
        if kept_infos < 1 or max_pending < 1 or kept_gone < 1:
            raise ValueError(
                f"kept_infos = {kept_infos}, max_pending = {max_pending}, "
                f"kept_gone = {kept_gone}: each must be >= 1"
            )
        self._kept_infos = kept_infos
        self._max_pending = max_pending
        self._kept_gone = kept_gone
        self._infos: OrderedDict[StampKey, Intrinsics] = OrderedDict()
        self._pending: OrderedDict[StampKey, HeldImage] = OrderedDict()
        self._gone: OrderedDict[StampKey, float] = OrderedDict()

    @property
    def pending(self) -> int:
        """How many images are held."""
        return len(self._pending)

    def info(self, key: StampKey) -> Intrinsics | None:
        """The intrinsics of the info stamped ``key``; None: none has come."""
        return self._infos.get(key)

    def hold(self, key: StampKey, msg: Any, wait_s: float, now: float) -> list[HeldImage]:
        """Hold the image ``msg`` stamped ``key`` until ``now + wait_s`` for its info.

        Returns:
            The images that must go on at once without their info: the oldest held when
            ``max_pending`` are already held, or an image of the same stamp held before.
        """
        out = []
        previous = self._pending.pop(key, None)
        if previous is not None:
            out.append(previous)
        while len(self._pending) >= self._max_pending:
            out.append(self._pending.popitem(last=False)[1])
        self._pending[key] = HeldImage(key, msg, now, now + wait_s)
        return out

    def add_info(self, key: StampKey, intrinsics: Intrinsics, now: float) -> InfoArrival:
        """Keep the info stamped ``key``; release the image held for it (:class:`InfoArrival`)."""
        self._infos[key] = intrinsics
        self._infos.move_to_end(key)
        while len(self._infos) > self._kept_infos:
            self._infos.popitem(last=False)
        released = self._pending.pop(key, None)
        gone_at = self._gone.pop(key, None)
        return InfoArrival(released, None if gone_at is None else now - gone_at)

    def went_without(self, key: StampKey, image_at: float) -> None:
        """Note that the frame stamped ``key`` (its image came at ``image_at``) had no info."""
        self._gone[key] = image_at
        self._gone.move_to_end(key)
        while len(self._gone) > self._kept_gone:
            self._gone.popitem(last=False)

    def expired(self, now: float) -> list[HeldImage]:
        """Take the held images whose deadline is past (oldest first)."""
        out = [held for held in self._pending.values() if held.deadline <= now]
        for held in out:
            del self._pending[held.key]
        return out

    def take_all(self) -> list[HeldImage]:
        """Take every held image (oldest first)."""
        out = list(self._pending.values())
        self._pending.clear()
        return out

    def clear(self) -> None:
        """Forget the infos, the held images and the frames that went without."""
        self._infos.clear()
        self._pending.clear()
        self._gone.clear()
