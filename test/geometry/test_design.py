"""Design model: shipped designs, derived geometry, and every validation error's message."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from stent_instantiation.errors import DesignError, LimitError
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.fields import NAME_PATTERN
from stent_instantiation.io.resources import config_dir, resolve_design, shipped_designs
from stent_instantiation.io.yaml_file import loads_yaml

DESIGNS = config_dir() / "designs"


def base_design() -> dict:
    """A small valid design: three 10 mm stents of radius 10 mm, 2 mm gaps."""
    return {
        "name": "test",
        "segment_defaults": {
            "height_mm": 10.0,
            "radius_distal_mm": 10.0,
            "radius_proximal_mm": 10.0,
            "sine_cycles": 5,
            "vertices": 360,
        },
        "segments": [{}, {}, {}],
        "gaps_mm": 2.0,
        "fenestrations": [
            {"name": "f1", "angle_deg": 90.0, "center_height_mm": 17.0, "diameter_mm": 4.0}
        ],
        "scallops": [{"name": "s1", "angle_deg": 0.0, "width_mm": 6.0, "depth_mm": 4.0}],
        "markers": [
            {"type": 0, "angle_deg": 30.0, "height_mm": -3.0},
            {"type": 1, "angle_deg": 120.0, "height_mm": 4.5},
            {"type": 2, "angle_deg": 200.0, "height_mm": -4.5},
            {"type": 3, "angle_deg": 250.0, "height_mm": 4.0},
            {"type": 4, "angle_deg": 320.0, "height_mm": 0.0},
        ],
    }


def test_shipped_designs_load() -> None:
    names = {load_design(p).name for p in shipped_designs()}
    plain = {"paper_fig3c", "iliac", "fenestrated", "thoracic"}
    assert names == plain | {"iliac_coded", "fenestrated_coded", "thoracic_coded"}


def test_paper_fig3c_matches_the_paper() -> None:
    d = load_design(DESIGNS / "paper_fig3c.yaml")
    assert [s.height_mm for s in d.segments] == [17, 13, 13, 16, 21, 25]
    assert all(s.radius_distal_mm == 11.5 and s.radius_proximal_mm == 15.0 for s in d.segments)
    assert len(d.fenestrations) == 2 and len(d.scallops) == 1
    assert len(d.markers) == 5


@pytest.mark.parametrize(
    ("name", "height", "diameter"),
    [
        ("iliac", 90.0, (6.0, 10.0)),
        ("fenestrated", 117.0, (22.0, 30.0)),
        ("thoracic", 179.0, (30.0, 30.0)),
    ],
)
def test_experimental_grafts_are_sized_like_the_paper(
    name: str, height: float, diameter: tuple[float, float]
) -> None:
    d = load_design(DESIGNS / f"{name}.yaml")
    assert d.height_mm == pytest.approx(height, abs=1e-9)
    z = np.linspace(0.0, d.height_mm, 1001)
    r = d.graft_radius(z)
    assert 2 * r.min() == pytest.approx(diameter[0], abs=1e-3)
    assert 2 * r.max() == pytest.approx(diameter[1], abs=1e-3)
    if name == "fenestrated":
        assert len(d.fenestrations) == 2 and len(d.scallops) == 1


def test_segment_layout_and_marker_positions() -> None:
    d = Design.from_dict(base_design())
    # Segments 10 mm with 2 mm gaps: centres at 5, 17, 29; graft height 34.
    assert [s.center_height_mm for s in d.segments] == [5.0, 17.0, 29.0]
    assert d.height_mm == 34.0
    pts = d.segment_markers(1)
    for j, spec in enumerate(base_design()["markers"]):
        theta = math.radians(spec["angle_deg"])
        expected = [10 * math.cos(theta), 10 * math.sin(theta), 17.0 + spec["height_mm"]]
        np.testing.assert_allclose(pts[j], expected, atol=1e-12)
    np.testing.assert_allclose(d.segment_markers_local(1)[:, 2], [-3, 4.5, -4.5, 4, 0])
    assert d.all_markers().shape == (3, 5, 3)


def test_derived_radius_follows_stents_and_gaps() -> None:
    data = base_design()
    data["segments"] = [
        {"radius_distal_mm": 8.0, "radius_proximal_mm": 9.0},
        {"radius_distal_mm": 10.0, "radius_proximal_mm": 11.0},
        {"radius_distal_mm": 11.0, "radius_proximal_mm": 12.0},
    ]
    data["fenestrations"] = []
    data["scallops"] = []
    d = Design.from_dict(data)
    # Segment 0 spans 0..10 (8 -> 9 mm), gap 10..12 (9 -> 10 mm), segment 1 12..22.
    np.testing.assert_allclose(d.graft_radius([0, 5, 10, 11, 12, 17]), [8, 8.5, 9, 9.5, 10, 10.5])


def test_summary_json_contract() -> None:
    d = load_design(DESIGNS / "fenestrated.yaml")
    doc = d.to_summary()
    assert doc["name"] == "fenestrated"
    for seg, s in zip(doc["segments"], d.segments, strict=True):
        assert seg["index"] == s.index
        assert seg["center_mm"] == [0.0, 0.0, s.center_height_mm]
        assert [m["type"] for m in seg["markers"]] == [0, 1, 2, 3, 4]
        for m in seg["markers"]:
            assert len(m["position_mm"]) == 3


def test_resolve_design_by_name(tmp_path: Path) -> None:
    assert resolve_design("iliac") == DESIGNS / "iliac.yaml"
    assert resolve_design("iliac.yaml") == DESIGNS / "iliac.yaml"
    own = tmp_path / "iliac.yaml"
    own.write_text("x: 1")
    assert resolve_design(own) == own


# --------------------------------------------------------------------------- errors
def _set(data: dict, path: str, value: object) -> dict:
    data = copy.deepcopy(data)
    node = data
    parts = path.replace("]", "").replace("[", ".").split(".")
    for part in parts[:-1]:
        node = node[int(part)] if part.isdigit() else node[part]
    last = parts[-1]
    if value is _DELETE:
        del node[int(last) if last.isdigit() else last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return data


_DELETE = object()

ERROR_CASES = [
    # (field path, new value, expected substrings of the message)
    ("colour", "red", ["<top level>", "unknown key 'colour'"]),
    ("segments[1].colour", "red", ["segments[1]", "unknown key 'colour'"]),
    ("segment_defaults.height", 3, ["segment_defaults", "unknown key 'height'"]),
    ("name", _DELETE, ["name: required field is missing"]),
    ("segments[2].height_mm", -3.0, ["segments[2].height_mm", "must be > 0", "-3.0"]),
    ("segments[0].radius_distal_mm", 0.0, ["segments[0].radius_distal_mm", "must be > 0"]),
    ("segments[1].height_mm", "tall", ["segments[1].height_mm", "must be a number", "'tall'"]),
    ("segments[1].height_mm", float("nan"), ["segments[1].height_mm", "must be finite"]),
    ("segments[0].sine_cycles", 2.5, ["segments[0].sine_cycles", "must be an integer", "2.5"]),
    ("segments[0].sine_cycles", True, ["segments[0].sine_cycles", "must be an integer"]),
    ("segments[0].vertices", 12, ["segments[0].vertices", ">= 4 * sine_cycles", "12"]),
    ("segments", [], ["segments", "at least one stent segment"]),
    ("gaps_mm", [2.0], ["gaps_mm", "n_segments - 1 = 2", "[2.0]"]),
    ("gaps_mm", [2.0, 0.0], ["gaps_mm[1]", "must be > 0", "0.0"]),
    ("graft", {"distal_margin_mm": -1.0}, ["graft.distal_margin_mm", "must be >= 0", "-1.0"]),
    ("graft", {"radius_mm": [[0, 10], [20, 10]]}, ["graft.radius_mm", "from 0 to its height 34"]),
    ("graft", {"radius_mm": [[0, 10], [0, 10], [34, 10]]}, ["graft.radius_mm", "increase"]),
    ("graft", {"radius_mm": 14.0}, ["segments[0]", "stent radius differs from the graft radius"]),
    ("markers[3].height_mm", 5.5, ["markers[3].height_mm", "outside segments[0]", "5.5"]),
    ("markers[4].type", 0, ["markers", "types must be 0 .. 4", "[0, 1, 2, 3, 0]"]),
    ("markers[4].type", -1, ["markers[4].type", "must be >= 0", "-1"]),
    (
        "markers",
        [{"type": i, "angle_deg": 90.0 * i, "height_mm": 0} for i in range(3)],
        ["markers", "at least 4 markers", "got 3"],
    ),
    (
        "markers",
        [{"type": i, "angle_deg": 60.0 * i + 20, "height_mm": 1.0} for i in range(5)],
        ["markers", "coplanar", "segments[0]"],
    ),
    (
        "markers[2]",
        {"type": 2, "angle_deg": 30.2, "height_mm": -3.0},
        ["markers[2]", "duplicate marker", "type 2", "type 0"],
    ),
    (
        "markers[1]",
        {"type": 1, "angle_deg": 90.0, "height_mm": 0.0},
        ["markers[1]", "inside fenestration 'f1'", "segments[1]"],
    ),
    (
        "fenestrations[0].center_height_mm",
        33.0,
        ["fenestrations[0].center_height_mm", "outside the graft"],
    ),
    ("fenestrations[0].diameter_mm", -4.0, ["fenestrations[0].diameter_mm", "must be > 0", "-4.0"]),
    ("fenestrations[0].width_mm", 4.0, ["fenestrations[0].diameter_mm", "not both"]),
    (
        "fenestrations[0]",
        {
            "name": "f1",
            "angle_deg": 90.0,
            "center_height_mm": 17.0,
            "width_mm": 40.0,
            "height_mm": 4.0,
        },
        ["fenestrations[0].width_mm", "half the graft circumference"],
    ),
    (
        "fenestrations[0]",
        {"name": "f1", "angle_deg": 90.0, "center_height_mm": 17.0},
        ["fenestrations[0].diameter_mm", "needs diameter_mm"],
    ),
    ("fenestrations[0].name", "", ["fenestrations[0].name", "non-empty string"]),
    ("fenestrations[0].name", 42, ["fenestrations[0].name", "non-empty string", "42"]),
    (
        "fenestrations",
        [
            {"name": "a", "angle_deg": 90.0, "center_height_mm": 17.0, "diameter_mm": 4.0},
            {"name": "b", "angle_deg": 100.0, "center_height_mm": 18.0, "diameter_mm": 4.0},
        ],
        ["fenestrations[1]", "'b' overlaps fenestrations[0] 'a'"],
    ),
    (
        "fenestrations",
        [
            {"name": "a", "angle_deg": 0.0, "center_height_mm": 28.0, "diameter_mm": 4.0},
        ],
        ["scallops[0]", "'s1' overlaps fenestrations[0] 'a'"],
    ),
    (
        "fenestrations",
        [
            {"name": "s1", "angle_deg": 180.0, "center_height_mm": 17.0, "diameter_mm": 2.0},
        ],
        ["name", "duplicate hole name 's1'"],
    ),
    ("scallops[0].depth_mm", 40.0, ["scallops[0].depth_mm", "past the graft's distal end"]),
    ("scallops[0].angle_deg", "front", ["scallops[0].angle_deg", "must be a number"]),
    ("marker_size_mm", [3.0, 1.0], ["marker_size_mm", "[axial_length, width, thickness]"]),
    ("marker_size_mm", [3.0, 1.0, 0.0], ["marker_size_mm[2]", "must be > 0"]),
    ("stent_wire_diameter_mm", -0.4, ["stent_wire_diameter_mm", "must be > 0"]),
]


@pytest.mark.parametrize(
    ("path", "value", "expected"), ERROR_CASES, ids=[c[0] for c in ERROR_CASES]
)
def test_validation_error_names_field_and_value(
    path: str, value: object, expected: list[str]
) -> None:
    data = _set(base_design(), path, value)
    with pytest.raises(DesignError) as info:
        Design.from_dict(data, source="bad.yaml")
    message = str(info.value)
    assert message.startswith("bad.yaml: "), message
    for part in expected:
        assert part in message, f"{part!r} not in {message!r}"


def test_base_design_is_valid() -> None:
    # The error cases above start from a valid design: each error is the one injected.
    Design.from_dict(base_design())


def test_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(_set(base_design(), "segments[0].height_mm", 0)))
    with pytest.raises(DesignError, match=r"broken\.yaml: segments\[0\]\.height_mm: must be > 0"):
        load_design(path)
    path.write_text("name: [unclosed")
    with pytest.raises(DesignError, match=r"broken\.yaml: not valid YAML"):
        load_design(path)
    with pytest.raises(DesignError, match=r"missing\.yaml: cannot read design file"):
        load_design(tmp_path / "missing.yaml")
    path.write_text("- just\n- a list\n")
    with pytest.raises(DesignError, match=r"broken\.yaml: <top level>: must be a mapping"):
        load_design(path)


def test_design_error_is_a_value_error() -> None:
    with pytest.raises(ValueError):
        Design.from_dict({"name": "x"})


# --------------------------------------------------------------------------- limits and names
def _long(n: int) -> list[dict]:
    return [{"type": i, "angle_deg": (7.0 * i) % 360, "height_mm": 0.0} for i in range(n)]


LIMIT_CASES = [
    # (field path, new value, expected substrings): each a LimitError and a DesignError.
    ("stent_wire_diameter_mm", 1e308, ["stent_wire_diameter_mm", "(0, 5] mm", "1e+308"]),
    (
        "segment_defaults.vertices",
        10**30,
        ["segment_defaults.vertices", "[4, 100000]", "1" + "0" * 30],
    ),
    ("segments[0].sine_cycles", 10**6, ["segments[0].sine_cycles", "[1, 64]"]),
    (
        "fenestrations[0].angle_deg",
        1e30,
        ["fenestrations[0].angle_deg", "[-360, 360] deg", "1e+30"],
    ),
    ("markers[0].angle_deg", -1e30, ["markers[0].angle_deg", "[-360, 360] deg"]),
    ("markers[0].height_mm", 1e300, ["markers[0].height_mm", "[-100, 100] mm"]),
    ("markers[0].type", 10**30, ["markers[0].type", "[0, 31]"]),
    ("segments[0].height_mm", 1e6, ["segments[0].height_mm", "(0, 200] mm", "1000000.0"]),
    ("segments[1].radius_proximal_mm", 1e9, ["segments[1].radius_proximal_mm", "(0, 50] mm"]),
    ("gaps_mm", 1e12, ["gaps_mm[0]", "(0, 200] mm"]),
    ("graft", {"proximal_margin_mm": 1e20}, ["graft.proximal_margin_mm", "[0, 200] mm"]),
    ("graft", {"radius_mm": 1e6}, ["graft.radius_mm", "(0, 50] mm"]),
    ("graft", {"radius_mm": [[0, 10], [1e9, 10]]}, ["graft.radius_mm[1][0]", "[0, 1000] mm"]),
    (
        "fenestrations[0].center_height_mm",
        1e300,
        ["fenestrations[0].center_height_mm", "(0, 1000]"],
    ),
    ("fenestrations[0].diameter_mm", 1e300, ["fenestrations[0].diameter_mm", "(0, 200] mm"]),
    ("scallops[0].width_mm", 1e300, ["scallops[0].width_mm", "(0, 200] mm"]),
    ("marker_size_mm", [3.0, 1.0, 1e308], ["marker_size_mm[2]", "(0, 20] mm"]),
    ("segments", [{}] * 65, ["segments: 65 entries", "limit of 64"]),
    ("markers", _long(33), ["markers: 33 entries", "limit of 32"]),
    ("markers", _long(10_000), ["markers: 10000 entries", "limit of 32"]),
    (
        "fenestrations",
        [{"name": "f", "angle_deg": 0, "center_height_mm": 1, "diameter_mm": 1}] * 17,
        ["fenestrations: 17 entries", "limit of 16"],
    ),
    ("scallops", [None] * 9, ["scallops: 9 entries", "limit of 8"]),
    ("graft", {"radius_mm": [[0, 10]] * 1025}, ["graft.radius_mm: 1025 entries"]),
    ("description", "x" * 2001, ["description: 2001 characters", "limit of 2000"]),
    (
        "segment_defaults.height_mm",
        199.0,
        ["segments: the graft is", "more than the limit of (0, 1000] mm"],
    ),
]


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    LIMIT_CASES,
    ids=[c[0] + str(i) for i, c in enumerate(LIMIT_CASES)],
)
def test_limits_are_refused_with_range_messages(
    path: str, value: object, expected: list[str]
) -> None:
    data = _set(base_design(), path, value)
    if path == "segment_defaults.height_mm":
        data["segments"] = [{}] * 6  # 6 x 199 mm + gaps: over the graft height limit
        data["fenestrations"], data["scallops"] = [], []
    with pytest.raises(LimitError) as info:
        Design.from_dict(data, source="bad.yaml")
    assert isinstance(info.value, DesignError)
    message = str(info.value)
    assert message.startswith("bad.yaml: ") and "\n" not in message and len(message) < 400
    for part in expected:
        assert part in message, f"{part!r} not in {message!r}"


NAME_CASES = ["../../x", "renal/left", "renal\nleft", "renal left", "1st", "a__b", "_x", "x.ply"]


@pytest.mark.parametrize("bad", NAME_CASES)
@pytest.mark.parametrize("path", ["name", "fenestrations[0].name", "scallops[0].name"])
def test_names_are_topic_and_file_safe(path: str, bad: str) -> None:
    with pytest.raises(DesignError) as info:
        Design.from_dict(_set(base_design(), path, bad), source="bad.yaml")
    message = str(info.value)
    assert message.startswith(f"bad.yaml: {path}: must be a name") and "\n" not in message


def test_names_differing_only_in_case_are_different_topics() -> None:
    data = base_design()
    data["scallops"][0]["name"] = "F1"  # fenestrations[0] is "f1"
    d = Design.from_dict(data)
    assert [h.name for h in d.holes] == ["f1", "F1"]


def test_shipped_names_follow_the_rule() -> None:
    for path in shipped_designs():
        d = load_design(path)
        for name in [d.name, *(h.name for h in d.holes)]:
            assert NAME_PATTERN.fullmatch(name) and "__" not in name, (path, name)


def test_description_must_be_text() -> None:
    with pytest.raises(
        DesignError, match=r"bad\.yaml: description: must be a string, got \[1, 2\]"
    ):
        Design.from_dict(_set(base_design(), "description", [1, 2]), source="bad.yaml")


def test_large_designs_are_refused_fast(tmp_path: Path) -> None:
    """10,000 markers (466 KB of YAML) are refused by the node count, before being built."""
    path = tmp_path / "m10k.yaml"
    path.write_text(yaml.safe_dump(_set(base_design(), "markers", _long(10_000))))
    with pytest.raises(LimitError) as info:
        load_design(path)
    assert isinstance(info.value, DesignError)
    assert str(path) in str(info.value) and "limit of 20000 nodes" in str(info.value)


def test_duplicate_yaml_keys_in_a_design(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(yaml.safe_dump(base_design()) + "name: other\n")
    with pytest.raises(DesignError, match=r"dup\.yaml: line \d+: duplicate key 'name'"):
        load_design(path)


def test_largest_valid_counts_fit_the_yaml_node_limit() -> None:
    """Every count at its limit stays well inside yaml.nodes (the table's claim)."""
    big = {
        "name": "big",
        "segments": [
            {
                "height_mm": 1,
                "radius_distal_mm": 1,
                "radius_proximal_mm": 1,
                "sine_cycles": 1,
                "vertices": 4,
            }
        ]
        * 64,
        "gaps_mm": [1.0] * 63,
        "graft": {"distal_margin_mm": 0, "proximal_margin_mm": 0, "radius_mm": [[0, 1]] * 1024},
        "fenestrations": [
            {"name": "f", "angle_deg": 0, "center_height_mm": 1, "width_mm": 1, "height_mm": 1}
        ]
        * 16,
        "scallops": [{"name": "s", "angle_deg": 0, "width_mm": 1, "depth_mm": 1}] * 8,
        "markers": [{"type": 0, "angle_deg": 0, "height_mm": 0}] * 32,
        "marker_size_mm": [1, 1, 1],
        "stent_wire_diameter_mm": 0.4,
        "description": "x",
    }
    text = yaml.safe_dump(big)
    assert loads_yaml(text, "big.yaml", DesignError) == big
    events = sum(
        1 for e in yaml.parse(text) if isinstance(e, (yaml.ScalarEvent, yaml.CollectionStartEvent))
    )
    assert events < 5000
