"""Reading a text input file: its size bounded before it is read, UTF-8 checked.

The one way the package reads a YAML or JSON file's text
(:func:`~stent_instantiation.io.yaml_file.read_yaml`,
:func:`~stent_instantiation.io.json_file.read_json`). At most ``max_bytes + 1`` bytes
are read (a regular file over the limit is not read at all), so a FIFO, ``/dev/zero`` or
a huge file cannot fill the memory, and binary garbage is refused as "not UTF-8 text"
with the offset of the first bad byte.
"""

from __future__ import annotations

import os
from pathlib import Path

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io.limits import limit_error
from stent_instantiation.io.messages import one_line, source_name


def read_bytes(
    path: str | Path, error: type[StentInstantiationError], what: str, max_bytes: int
) -> bytes:
    """The content of ``path``, at most ``max_bytes`` bytes long.

    Args:
        path: the file.
        error: the error type of this kind of file (``DesignError``, ``CArmError`` ...).
        what: what the file is, for messages (``"design"``, ``"markers JSON"``).
        max_bytes: the largest allowed size (a limit of :data:`~.limits.LIMITS`).

    Raises:
        error: the file cannot be opened or read (a folder, missing, no permission).
        LimitError: (also ``error``) the file is longer than ``max_bytes``.
    """
    name = source_name(path)
    too_big = limit_error(error)(
        f"{name}: the {what} file is larger than the limit of {max_bytes} bytes"
    )
    try:
        with open(path, "rb") as f:
            if os.fstat(f.fileno()).st_size > max_bytes:  # a regular file: not read at all
                raise too_big
            data = f.read(max_bytes + 1)  # a device or a pipe: read at most this much
    except OSError as exc:
        reason = one_line(str(exc.strerror or exc), 100)
        raise error(f"{name}: cannot read {what} file ({reason})") from None
    if len(data) > max_bytes:
        raise too_big
    return data


def read_text(
    path: str | Path, error: type[StentInstantiationError], what: str, max_bytes: int
) -> str:
    """The UTF-8 text of ``path`` (:func:`read_bytes`, then decoded; a BOM is dropped).

    Raises:
        error: unreadable, or not UTF-8 text (the message gives the first bad byte).
        LimitError: (also ``error``) the file is larger than ``max_bytes``.
    """
    data = read_bytes(path, error, what, max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(
            f"{source_name(path)}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
            f"{exc.start}); a {what} file is text"
        ) from None
