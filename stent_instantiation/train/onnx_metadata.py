"""The ``metadata_props`` of an ONNX model proto (no torch; needs the ``onnx`` package)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def set_metadata(proto: Any, entries: Mapping[str, str], keep: bool = True) -> None:
    """Write ``entries`` into ``proto.metadata_props`` (an ``onnx.ModelProto``), in order.

    ``keep``: the existing entries stay (those named in ``entries`` are replaced);
    otherwise they are all removed first.
    """
    props = {p.key: p.value for p in proto.metadata_props} if keep else {}
    props.update({str(k): str(v) for k, v in entries.items()})
    del proto.metadata_props[:]
    for key, value in props.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
