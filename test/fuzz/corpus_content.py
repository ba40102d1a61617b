"""The fuzz corpus's building blocks: :class:`FuzzCase` and the content cases are made of.

A case is one ``stent-instantiation`` command line with the files it reads and what a
correct command line does with it (``expect``):

- :data:`BAD` (bad input): exit status 2 and one line on stderr that names one of
  ``names`` (the input file, the option, or the output path);
- :data:`INPUT` (well-formed, possibly useless input): exit status 0, or 2 with such a
  line; 1 (an internal error) is a defect;
- :data:`OK` (a control): exit status 0.

Paths in ``argv`` are templates: ``{file:NAME}`` is the case's file ``NAME`` (a name
ending in ``/`` is a folder), ``{tmp}`` the case's own empty folder
(:meth:`FuzzCase.materialise`). The content helpers (PNG files with any header, YAML
documents of the shipped design and C-arm, exact marker centres, nesting, alias bombs)
are deterministic given their ``random.Random``.
"""

from __future__ import annotations

import json
import random
import struct
import zlib
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

BAD, INPUT, OK = "bad", "input", "ok"

MARKERS = "{file:markers.json}"
SOLVE = ("solve", "--design", "fenestrated", "--markers", MARKERS, "--out", "{tmp}/r.json")
DESIGN = "{file:design.yaml}"
CARM = "{file:carm.yaml}"
IMAGE = "{file:image.png}"
MODEL = "{file:model.onnx}"


@dataclass(frozen=True)
class FuzzCase:
    """One command line and the files it reads (module docstring).

    Attributes:
        kind: what is malformed, ``"markers.nesting"``.
        argv: the arguments after ``stent-instantiation``, with templates.
        files: file name -> content (a name ending in ``/``: a folder).
        expect: :data:`BAD`, :data:`INPUT` or :data:`OK`.
        names: texts (templates) one of which an exit-2 message must contain.
        case_id: a unique, file-safe name.
    """

    kind: str
    argv: tuple[str, ...]
    files: dict[str, bytes] = field(default_factory=dict)
    expect: str = BAD
    names: tuple[str, ...] = ()
    case_id: str = ""

    def materialise(self, folder: Path) -> tuple[list[str], list[str]]:
        """Write the files into ``folder``; the argv and the names, templates filled in."""
        folder.mkdir(parents=True, exist_ok=True)
        work = folder / "tmp"
        work.mkdir(exist_ok=True)
        values = {"{tmp}": str(work)}
        for name, content in self.files.items():
            path = folder / name.rstrip("/")
            if name.endswith("/"):
                path.mkdir(exist_ok=True)
            else:
                path.write_bytes(content)
            values["{file:" + name.rstrip("/") + "}"] = str(path)

        def fill(text: str) -> str:
            for key, value in values.items():
                text = text.replace(key, value)
            return text

        return [fill(a) for a in self.argv], [Path(fill(n)).name or fill(n) for n in self.names]


# ------------------------------------------------------------------ shared content


@cache
def config_text(folder: str, name: str) -> str:
    from stent_instantiation.io.resources import config_dir

    return (config_dir() / folder / f"{name}.yaml").read_text()


def design_doc() -> dict[str, Any]:
    return yaml.safe_load(config_text("designs", "fenestrated"))


def carm_doc() -> dict[str, Any]:
    return yaml.safe_load(config_text("carm", "flat_panel_512"))


def dump(doc: Any) -> bytes:
    return yaml.safe_dump(doc, sort_keys=False).encode()


def markers_doc(points: Any, labels: Any = None) -> dict[str, Any]:
    out = []
    for i, (u, v) in enumerate(points):
        s, t = (None, None) if labels is None else labels[i]
        out.append({"u": u, "v": v, "segment": s, "type": t})
    return {"markers": out}


#: Two unlabelled centres: well-formed, but no segment can be posed (exit 2, naming them).
FEW = json.dumps(markers_doc([(100.0, 120.0), (140.0, 160.0)])).encode()


@cache
def good_markers() -> tuple[tuple[float, float, int, int], ...]:
    """The 25 exact centres of a rigid fenestrated deployment seen AP on flat_panel_512."""
    from stent_instantiation.geometry.carm import load_carm, project_points
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.io.resources import resolve_carm, resolve_design
    from stent_instantiation.sim.deployment import DeploymentParams, deploy

    design = load_design(resolve_design("fenestrated"))
    carm = load_carm(resolve_carm("flat_panel_512")).with_angles(15.0, 0.0)
    rng = np.random.default_rng(4)
    dep = deploy(design, DeploymentParams.random(rng, "rigid"), rng)
    R, t = carm.camera_from_isocenter()
    uv = project_points((dep.marker_positions @ R.T + t).reshape(-1, 3), carm)
    return tuple((float(u), float(v), i // 5, i % 5) for i, (u, v) in enumerate(uv.reshape(-1, 2)))


def png(
    width: int, height: int, pixels: bytes | None = None, depth: int = 8, colour: int = 0
) -> bytes:
    """A PNG file written byte by byte (any header, including lying ones)."""

    def chunk(tag: bytes, data: bytes) -> bytes:
        body = tag + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    idat = zlib.compress(pixels if pixels is not None else b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def grey_png(width: int, height: int, depth: int = 8) -> bytes:
    """A valid single-channel gradient PNG (compresses to a few kB)."""
    bpp = depth // 8
    row = bytes((x * 7) % 256 for x in range(width * bpp))
    return png(width, height, b"".join(b"\0" + row for _ in range(height)), depth, 0)


def encoded(image: np.ndarray, ext: str) -> bytes:
    import cv2

    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


def flip(data: bytes, rng: random.Random, n: int) -> bytes:
    b = bytearray(data)
    for _ in range(n):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def leaves(doc: Any, path: tuple = ()) -> list[tuple]:
    """Paths of the numeric leaves of a YAML document."""
    if isinstance(doc, dict):
        return [p for k, v in doc.items() for p in leaves(v, (*path, k))]
    if isinstance(doc, list):
        return [p for i, v in enumerate(doc) for p in leaves(v, (*path, i))]
    ok = isinstance(doc, int | float) and not isinstance(doc, bool)
    return [path] if ok else []


def _set(doc: Any, path: tuple, value: Any) -> Any:
    target = doc
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return doc


def mutated(doc: dict, rng: random.Random, value: Any) -> bytes:
    return dump(_set(doc, rng.choice(leaves(doc)), value))


def nesting(rng: random.Random, opener: str, closer: str) -> str:
    depth = rng.choice([501, 1000, 5000, 50_000])
    return opener * depth + closer * depth


def alias_bomb(rng: random.Random, key: str) -> bytes:
    levels, fan = rng.choice([(6, 9), (8, 9), (9, 10)])
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * fan) + "]")
    lines.append(f"{key}: *l{levels - 1}")
    return ("\n".join(lines) + "\n").encode()


def binary_bytes(rng: random.Random) -> bytes:
    return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4096)))


@cache
def shipped_model() -> bytes:
    from stent_instantiation.io.resources import DEFAULT_MODEL_PATH

    return DEFAULT_MODEL_PATH.read_bytes()
