"""Fuzz cases of the text inputs: markers JSON (``solve``), design and C-arm YAML.

Each ``_m_*`` (markers), ``_d_*`` (design, run by ``design show``, ``--json``, ``solve``
or ``simulate``) and ``_c_*`` (C-arm, run by ``solve``) function draws one case of its
kind from a ``random.Random``; :data:`TEXT_KINDS` lists them (corpus_content has the
expectations' meaning).
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from typing import Any

from corpus_content import (
    BAD,
    CARM,
    DESIGN,
    FEW,
    INPUT,
    MARKERS,
    OK,
    SOLVE,
    FuzzCase,
    alias_bomb,
    binary_bytes,
    carm_doc,
    config_text,
    design_doc,
    dump,
    good_markers,
    markers_doc,
    mutated,
    nesting,
)

# ------------------------------------------------------------------ markers JSON (solve)


def _markers_case(kind: str, content: bytes | str, expect: str = BAD) -> FuzzCase:
    data = content.encode() if isinstance(content, str) else content
    return FuzzCase(kind, SOLVE, {"markers.json": data}, expect, ("markers.json",))


def _m_nesting(rng: random.Random) -> FuzzCase:
    depth = rng.choice([501, 1000, 5000, 50_000])
    if rng.random() < 0.5:
        inner = "[" * depth + "]" * depth
    else:
        inner = '{"u": ' * depth + "1" + "}" * depth
    return _markers_case("markers.nesting", '{"markers": [' + inner + "]}")


def _m_huge_number(rng: random.Random) -> FuzzCase:
    digits = rng.choice([20, 309, 400, 4300, 5000])
    big = "9" * digits
    key = rng.choice(["u", "v", "segment", "type"])
    entry = {"u": 10.0, "v": 20.0, "segment": 0, "type": 0}
    text = json.dumps({"markers": [entry]}).replace(
        f'"{key}": ' + json.dumps(entry[key]), f'"{key}": {big}'
    )
    return _markers_case("markers.huge_number", text)


def _m_float_overflow(rng: random.Random) -> FuzzCase:
    literal = rng.choice(["1e400", "-1e400", "1e309", "NaN", "Infinity", "-Infinity"])
    u, v = (literal, "1") if rng.random() < 0.5 else ("1", literal)
    return _markers_case("markers.non_finite", f'{{"markers": [{{"u": {u}, "v": {v}}}]}}')


def _m_wrong_type(rng: random.Random) -> FuzzCase:
    value = rng.choice([True, False, "123.5", "1e3", "", [1], {"x": 1}, None])
    key = rng.choice(["u", "v", "segment", "type"])
    entry: dict[str, Any] = {"u": 10.0, "v": 20.0, "segment": 1, "type": 2}
    entry[key] = value
    if key in ("segment", "type") and value is None:
        entry[key] = 1.5
    return _markers_case("markers.wrong_value_type", json.dumps({"markers": [entry]}))


def _m_wrong_shape(rng: random.Random) -> FuzzCase:
    doc = rng.choice(
        [
            [],
            "markers",
            5,
            None,
            {"markers": {}},
            {"markers": "x"},
            {"markers": 5},
            {"markers": None},
            {"markers": [5]},
            {"markers": ["x"]},
            {"markers": [[1, 2]]},
            {"markers": [None]},
            {"Markers": []},
        ]
    )
    return _markers_case("markers.wrong_shape", json.dumps(doc))


def _m_missing(rng: random.Random) -> FuzzCase:
    entry = rng.choice([{"u": 1.0}, {"v": 1.0}, {}, {"segment": 0, "type": 0}])
    return _markers_case("markers.missing_field", json.dumps({"markers": [entry]}))


def _m_unknown_key(rng: random.Random) -> FuzzCase:
    key = rng.choice(["x", "colour\nred", "k" * 100_000, "\u202e", "\x07bell", "u "])
    return _markers_case(
        "markers.unknown_key", json.dumps({"markers": [{"u": 1.0, "v": 2.0, key: 0}]})
    )


def _m_bad_label(rng: random.Random) -> FuzzCase:
    entry = rng.choice(
        [
            {"segment": -1, "type": 0},
            {"segment": 99, "type": 0},
            {"segment": 0, "type": 99},
            {"segment": 0},
            {"type": 3},
            {"segment": 2**63, "type": 0},
            {"segment": 0, "type": -5},
        ]
    )
    return _markers_case(
        "markers.bad_label", json.dumps({"markers": [{"u": 1.0, "v": 2.0, **entry}]})
    )


def _m_empty(rng: random.Random) -> FuzzCase:
    return _markers_case("markers.empty", rng.choice([b"", b" ", b"\n", b"\t\r\n", b"\0"]))


def _m_binary(rng: random.Random) -> FuzzCase:
    return _markers_case("markers.binary", binary_bytes(rng))


def _m_encoding(rng: random.Random) -> FuzzCase:
    text = FEW.decode()
    data = rng.choice(
        [
            b"\xef\xbb\xbf" + FEW,
            text.encode("utf-16"),
            text.encode("utf-32"),
            FEW.replace(b'"markers"', b'"m\xe9rkers"'),
            FEW[:-1] + b', "x": "\xff\xfe"}',
            FEW.replace(b"100.0", b"\xc3\x28"),
        ]
    )
    return _markers_case("markers.encoding", data)


def _m_too_many(rng: random.Random) -> FuzzCase:
    n = rng.choice([20_000, 50_000, 100_000])
    pts = [(round(rng.uniform(0, 511), 2), round(rng.uniform(0, 511), 2)) for _ in range(n)]
    return _markers_case("markers.too_many", json.dumps(markers_doc(pts)))


def _m_random(rng: random.Random) -> FuzzCase:
    n = rng.randrange(0, 61)
    pts = [(rng.uniform(-50, 560), rng.uniform(-50, 560)) for _ in range(n)]
    labels = None
    if rng.random() < 0.4:
        labels = [(rng.randrange(5), rng.randrange(5)) for _ in range(n)]
    return _markers_case("markers.random", json.dumps(markers_doc(pts, labels)), INPUT)


def _m_cluster(rng: random.Random) -> FuzzCase:
    cu, cv = rng.uniform(20, 490), rng.uniform(20, 490)
    pts = [(cu + rng.uniform(0, 5), cv + rng.uniform(0, 5)) for _ in range(25)]
    labels = [(i // 5, i % 5) for i in range(25)] if rng.random() < 0.5 else None
    return _markers_case("markers.cluster", json.dumps(markers_doc(pts, labels)), INPUT)


def _m_perturbed(rng: random.Random) -> FuzzCase:
    sigma = rng.choice([0.0, 0.5, 5.0, 50.0])
    entries = [
        {"u": u + rng.gauss(0, sigma), "v": v + rng.gauss(0, sigma), "segment": s, "type": t}
        for u, v, s, t in good_markers()
        if rng.random() > 0.15
    ]
    for e in entries:
        if rng.random() < 0.7:
            e["segment"] = e["type"] = None
    entries += [
        {"u": rng.uniform(0, 511), "v": rng.uniform(0, 511)} for _ in range(rng.randrange(4))
    ]
    rng.shuffle(entries)
    return _markers_case("markers.perturbed", json.dumps({"markers": entries}), INPUT)


def _m_huge_coordinates(rng: random.Random) -> FuzzCase:
    scale = 10.0 ** rng.choice([6, 30, 150, 300])
    pts = [(rng.uniform(-1, 1) * scale, rng.uniform(-1, 1) * scale) for _ in range(25)]
    return _markers_case("markers.huge_coordinates", json.dumps(markers_doc(pts)), INPUT)


def _m_duplicate_keys(rng: random.Random) -> FuzzCase:
    text = (
        '{"markers": [], "markers": '
        + json.dumps(markers_doc([(u, v) for u, v, _, _ in good_markers()[:3]])["markers"])
        + "}"
    )
    return _markers_case("markers.duplicate_keys", text, INPUT)


def _m_valid(rng: random.Random) -> FuzzCase:
    entries = [{"u": u, "v": v, "segment": None, "type": None} for u, v, _, _ in good_markers()]
    return FuzzCase(
        "markers.valid", SOLVE, {"markers.json": json.dumps({"markers": entries}).encode()}, OK
    )


# ------------------------------------------------------------------ design YAML


def _design_case(kind: str, content: bytes | str, expect: str = BAD, how: str = "") -> FuzzCase:
    data = content.encode() if isinstance(content, str) else content
    argv: tuple[str, ...] = ("design", "show", DESIGN)
    if how == "json":
        argv = (*argv, "--json")
    elif how == "solve":
        argv = ("solve", "--design", DESIGN, "--markers", MARKERS, "--out", "{tmp}/r.json")
    elif how == "simulate":
        argv = (
            "simulate",
            "--design",
            DESIGN,
            "--views",
            "1",
            "--background",
            "none",
            "--no-noise",
            "--out",
            "{tmp}/sim",
        )
    files = {"design.yaml": data}
    names: tuple[str, ...] = ("design.yaml",)
    if how == "solve":
        files["markers.json"] = FEW
        names = ("design.yaml",) if expect == BAD else ("design.yaml", "markers.json")
    return FuzzCase(kind, argv, files, expect, names)


def _how(rng: random.Random) -> str:
    return rng.choice(["", "", "json", "solve", "simulate"])


def _d_nesting(rng: random.Random) -> FuzzCase:
    text = "name: x\nsegments: " + rng.choice(
        [nesting(rng, "[", "]"), nesting(rng, "{a: ", "}").replace("{a: }", "{a: 1}")]
    )
    return _design_case("design.nesting", text, how=_how(rng))


def _d_alias_bomb(rng: random.Random) -> FuzzCase:
    return _design_case(
        "design.alias_bomb",
        alias_bomb(rng, rng.choice(["segments", "description", "name"])),
        how=_how(rng),
    )


def _d_duplicate_key(rng: random.Random) -> FuzzCase:
    text = config_text("designs", "fenestrated")
    text = rng.choice(
        [
            text + "\nname: other\n",
            text + "\ngaps_mm: 3.0\n",
            text.replace("{height_mm: 18,", "{height_mm: 18, height_mm: 30,", 1),
        ]
    )
    return _design_case("design.duplicate_key", text, how=_how(rng))


def _d_value(
    kind: str, values: list[Any], expect: str = BAD
) -> Callable[[random.Random], FuzzCase]:
    def make(rng: random.Random) -> FuzzCase:
        return _design_case(kind, mutated(design_doc(), rng, rng.choice(values)), expect, _how(rng))

    return make


def _d_bad_name(rng: random.Random) -> FuzzCase:
    doc = design_doc()
    bad = rng.choice(["../../x", "a/b", "x\ny", "", " ", "renal/left", "\0", "-rf", "a" * 10_000])
    if rng.random() < 0.5:
        doc["name"] = bad
    else:
        doc[rng.choice(["fenestrations", "scallops"])][0]["name"] = bad
    return _design_case("design.bad_name", dump(doc), how=_how(rng))


def _d_name_collision(rng: random.Random) -> FuzzCase:
    doc = design_doc()
    a, b = rng.choice(
        [("renal_left", "renal_left"), ("renal/left", "renal_left"), ("renal/left", "renal-left")]
    )
    doc["fenestrations"][0]["name"], doc["fenestrations"][1]["name"] = a, b
    return _design_case("design.name_collision", dump(doc), how=_how(rng))


def _d_missing(rng: random.Random) -> FuzzCase:
    doc = design_doc()
    if rng.random() < 0.5:
        del doc[rng.choice(["segments", "markers"])]
    else:
        del doc["segments"][rng.randrange(5)][rng.choice(["height_mm", "radius_distal_mm"])]
    return _design_case("design.missing_field", dump(doc), how=_how(rng))


def _d_wrong_shape(rng: random.Random) -> FuzzCase:
    doc: Any = rng.choice(
        [
            [1, 2],
            "fenestrated",
            5,
            True,
            {"segments": 5},
            {"segments": {}},
            {"markers": "x", "segments": []},
        ]
    )
    if isinstance(doc, dict):
        doc = {**design_doc(), **doc}
    return _design_case("design.wrong_shape", dump(doc), how=_how(rng))


def _d_empty(rng: random.Random) -> FuzzCase:
    return _design_case(
        "design.empty",
        rng.choice(["", "\n", "---\n", "~\n", "# comment\n", "...\n"]),
        how=_how(rng),
    )


def _d_binary(rng: random.Random) -> FuzzCase:
    return _design_case("design.binary", binary_bytes(rng), how=_how(rng))


def _d_encoding(rng: random.Random) -> FuzzCase:
    text = config_text("designs", "fenestrated").encode()
    data = rng.choice(
        [
            text.replace(b"Fenestrated main", b"Fen\xe9strated"),
            text.decode().encode("utf-16"),
            text.replace(b"name: fenestrated", b"name: fen\xff"),
        ]
    )
    return _design_case("design.encoding", data, how=_how(rng))


def _d_bom(rng: random.Random) -> FuzzCase:
    return _design_case(
        "design.bom", b"\xef\xbb\xbf" + config_text("designs", "fenestrated").encode(), INPUT
    )


def _d_syntax(rng: random.Random) -> FuzzCase:
    text = config_text("designs", "fenestrated")
    text = rng.choice(
        [
            text.replace("segments:\n", "segments:\n\t"),
            text.replace("{height_mm: 18,", "{height_mm: 18", 1),
            text + "\n  - bad: [\n",
            text.replace("markers:", "markers: : :"),
            "key: 'unterminated\n",
            text + "\n%YAML 1.1\n",
        ]
    )
    return _design_case("design.syntax", text, how=_how(rng))


def _d_python_tag(rng: random.Random) -> FuzzCase:
    tag = rng.choice(
        [
            "!!python/object/apply:os.system ['true']",
            "!!python/name:os.system",
            "!!binary AAAA",
            "!!set {a, b}",
        ]
    )
    return _design_case(
        "design.tag",
        config_text("designs", "fenestrated").replace("name: fenestrated", f"name: {tag}"),
        how=_how(rng),
    )


def _d_huge_count(rng: random.Random) -> FuzzCase:
    doc = design_doc()
    which = rng.choice(["vertices", "sine_cycles", "segments", "markers", "holes"])
    if which in ("vertices", "sine_cycles"):
        doc["segment_defaults"][which] = rng.choice([10**6, 10**9, 10**30])
    elif which == "segments":
        doc["segments"] = doc["segments"][:1] * rng.choice([1000, 10_000])
        doc["gaps_mm"] = 1.0
    elif which == "markers":
        doc["markers"] = [
            {"type": i, "angle_deg": float(i % 360), "height_mm": 0.0}
            for i in range(rng.choice([1000, 10_000]))
        ]
    else:
        doc["fenestrations"] = [
            {
                "name": f"f{i}",
                "angle_deg": float(i % 360),
                "center_height_mm": 50.0,
                "diameter_mm": 1.0,
            }
            for i in range(rng.choice([1000, 10_000]))
        ]
    return _design_case("design.huge_count", dump(doc), how=rng.choice(["", "solve"]))


def _d_unknown_key(rng: random.Random) -> FuzzCase:
    doc = design_doc()
    doc[rng.choice(["colour", "segmnets", "x\ny"])] = 1
    return _design_case("design.unknown_key", dump(doc), how=_how(rng))


def _d_shipped(rng: random.Random) -> FuzzCase:
    name = rng.choice(["fenestrated", "iliac", "paper_fig3c", "thoracic"])
    return _design_case(
        "design.shipped", config_text("designs", name), OK, rng.choice(["", "json"])
    )


# ------------------------------------------------------------------ C-arm YAML


def _carm_case(kind: str, content: bytes | str, expect: str = BAD) -> FuzzCase:
    data = content.encode() if isinstance(content, str) else content
    argv = (
        "solve",
        "--design",
        "fenestrated",
        "--carm",
        CARM,
        "--markers",
        MARKERS,
        "--out",
        "{tmp}/r.json",
    )
    names = ("carm.yaml",) if expect == BAD else ("carm.yaml", "markers.json")
    return FuzzCase(kind, argv, {"carm.yaml": data, "markers.json": FEW}, expect, names)


def _c_set(
    kind: str, key: str, values: list[Any], expect: str = BAD
) -> Callable[[random.Random], FuzzCase]:
    def make(rng: random.Random) -> FuzzCase:
        doc = carm_doc()
        doc[key] = rng.choice(values)
        return _carm_case(kind, dump(doc), expect)

    return make


def _c_value(kind: str, values: list[Any]) -> Callable[[random.Random], FuzzCase]:
    def make(rng: random.Random) -> FuzzCase:
        return _carm_case(kind, mutated(carm_doc(), rng, rng.choice(values)))

    return make


def _c_structure(rng: random.Random) -> FuzzCase:
    text = config_text("carm", "flat_panel_512")
    data = rng.choice(
        [
            ("name: x\nimage_size_px: " + nesting(rng, "[", "]")).encode(),
            alias_bomb(rng, "image_size_px"),
            (text + "\npixel_spacing_mm: 0.5\n").encode(),
            b"",
            b"[1, 2]\n",
            binary_bytes(rng),
            text.replace("flat_panel_512", "fl\xe4t").encode("latin-1"),
            (text + "\nextra_key: 1\n").encode(),
        ]
    )
    return _carm_case("carm.structure", data)


def _c_missing(rng: random.Random) -> FuzzCase:
    doc = carm_doc()
    del doc[
        rng.choice(
            ["source_to_detector_mm", "source_to_isocenter_mm", "pixel_spacing_mm", "image_size_px"]
        )
    ]
    return _carm_case("carm.missing_field", dump(doc))


def _c_shipped(rng: random.Random) -> FuzzCase:
    return _carm_case(
        "carm.shipped",
        config_text("carm", rng.choice(["flat_panel_512", "flat_panel_1024"])),
        INPUT,
    )


_HUGE = [1e308, -1e308, 1e30, 10**30, 1e300]
_NON_FINITE = [float("nan"), float("inf"), float("-inf")]
_WRONG_TYPES = [True, False, "12", "", [1, 2], {"a": 1}]
_IMAGE_SIZES = [[1e12, 1e12], [10**9, 10**9], [10**6, 10**6], [2**63, 1]]
_IMAGE_SHAPES = [[512], [512, 512, 3], "512x512", [0, 512], [-1, 512], [512.5, 512], [True, 512]]
_POINTS = [[1e300, 0], [float("nan"), 0], [1], "centre", [1, 2, 3]]

#: Kind -> generator of the text inputs.
TEXT_KINDS: dict[str, Callable[[random.Random], FuzzCase]] = {
    "markers.nesting": _m_nesting,
    "markers.huge_number": _m_huge_number,
    "markers.non_finite": _m_float_overflow,
    "markers.wrong_value_type": _m_wrong_type,
    "markers.wrong_shape": _m_wrong_shape,
    "markers.missing_field": _m_missing,
    "markers.unknown_key": _m_unknown_key,
    "markers.bad_label": _m_bad_label,
    "markers.empty": _m_empty,
    "markers.binary": _m_binary,
    "markers.encoding": _m_encoding,
    "markers.too_many": _m_too_many,
    "markers.random": _m_random,
    "markers.cluster": _m_cluster,
    "markers.perturbed": _m_perturbed,
    "markers.huge_coordinates": _m_huge_coordinates,
    "markers.duplicate_keys": _m_duplicate_keys,
    "markers.valid": _m_valid,
    "design.nesting": _d_nesting,
    "design.alias_bomb": _d_alias_bomb,
    "design.duplicate_key": _d_duplicate_key,
    "design.huge_magnitude": _d_value("design.huge_magnitude", _HUGE),
    "design.non_finite": _d_value("design.non_finite", _NON_FINITE),
    "design.wrong_value_type": _d_value("design.wrong_value_type", _WRONG_TYPES),
    "design.null_value": _d_value("design.null_value", [None], INPUT),
    "design.negative": _d_value("design.negative", [-1.0, -1e-9, -5], INPUT),
    "design.zero": _d_value("design.zero", [0, 0.0], INPUT),
    "design.bad_name": _d_bad_name,
    "design.name_collision": _d_name_collision,
    "design.missing_field": _d_missing,
    "design.wrong_shape": _d_wrong_shape,
    "design.empty": _d_empty,
    "design.binary": _d_binary,
    "design.encoding": _d_encoding,
    "design.bom": _d_bom,
    "design.syntax": _d_syntax,
    "design.tag": _d_python_tag,
    "design.huge_count": _d_huge_count,
    "design.unknown_key": _d_unknown_key,
    "design.shipped": _d_shipped,
    "carm.structure": _c_structure,
    "carm.missing_field": _c_missing,
    "carm.tiny_spacing": _c_set(
        "carm.tiny_spacing", "pixel_spacing_mm", [1e-300, 5e-324, 1e-12, 0.0, -0.5]
    ),
    "carm.huge_image": _c_set("carm.huge_image", "image_size_px", _IMAGE_SIZES),
    "carm.image_shape": _c_set("carm.image_shape", "image_size_px", _IMAGE_SHAPES),
    "carm.principal_point": _c_set("carm.principal_point", "principal_point_px", _POINTS),
    "carm.distances": _c_set(
        "carm.distances", "source_to_detector_mm", [-1000.0, 0.0, 1e308, 100.0, "far"]
    ),
    "carm.angles": _c_set(
        "carm.angles", "primary_angle_deg", [1e30, float("inf"), "LAO", None, [10]]
    ),
    "carm.value": _c_value("carm.value", [float("nan"), True, "1", 1e308, -1e308, [1]]),
    "carm.shipped": _c_shipped,
}
