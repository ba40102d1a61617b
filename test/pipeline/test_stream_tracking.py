"""``StreamInstantiator`` and the evaluate-streams protocol (lock-on tracking, issue #15)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stent_instantiation.evaluation.streams import (
    StreamsConfig,
    evaluate_design,
    main,
    streams_markdown,
)
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pipeline import StreamInstantiator
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.stream import FluoroStream, move_scene


def test_stream_instantiator_locks_then_tracks_and_refuses_noise() -> None:
    design = load_design(resolve_design("thoracic"))
    carm = load_carm(resolve_carm("flat_panel_512"))
    stream = FluoroStream(design, carm, seed=77)
    rng = np.random.default_rng(77)
    si = StreamInstantiator(design, carm)
    events, n_ok, wrong_ok = [], 0, 0
    for k in range(8):
        m = stream.motion_at(stream.time_s(k))
        scene = move_scene(stream.base_scene, m.R, m.t_mm)
        truth = synthetic_detections(scene.deployment.marker_positions, carm, rng, 0.5)
        res = si.solve(truth.uv)
        assert res.instantiation is not None, res.error
        events.append(res.event)
        segs = res.instantiation.segments
        right = segments_correct(
            [s.detections for s in res.instantiation.classification.segments],
            [s.status == SegmentStatus.FAILED for s in segs],
            truth,
        )
        ok = np.array([s.status == SegmentStatus.OK for s in segs])
        n_ok += int(ok.sum())
        wrong_ok += int((ok & ~right).sum())
        assert res.track is not None and res.track.tracked == (k > 0)
        # every ok segment carries a confidence above one half, every other one below
        for s in segs:
            assert (s.confidence > 0.5) == (s.status == SegmentStatus.OK)
    assert events[0] == "lock" and not any(events[1:])
    assert n_ok > 0 and wrong_ok == 0
    # a noise frame is refused (not raised) and resets the stream
    noise = np.random.default_rng(1).uniform(0, 511, (300, 2))
    refused = si.solve(noise)
    assert refused.instantiation is None and refused.error
    assert not si.locked


def test_evaluate_streams_counts_and_writes_reports(tmp_path) -> None:
    cfg = StreamsConfig(designs=("thoracic",), streams=1, frames=10, seed=1000)
    r = evaluate_design("thoracic", cfg)
    n = len(load_design(resolve_design("thoracic")).segments)
    assert r.statuses == n * 2  # frames 8 and 9: t = k / 15 >= 0.5 s
    assert 0 <= r.wrong_and_ok <= r.ok <= r.statuses
    assert r.right_and_ok <= r.right
    assert r.events[0] == (0, 0, "lock")
    md = streams_markdown([r], cfg)
    assert "| thoracic |" in md and "wrong given ok" in md


@pytest.mark.slow
def test_evaluate_streams_main(tmp_path) -> None:
    out = tmp_path / "streams"
    argv = ["--out", str(out), "--designs", "iliac", "--streams", "1", "--frames", "9"]
    assert main(argv) == 0
    doc = json.loads((out / "streams.json").read_text())
    assert doc["designs"][0]["design"] == "iliac"
    assert (out / "streams.md").read_text().startswith("# Evaluate streams")


def test_streams_config_names_a_bad_centre_source() -> None:
    with pytest.raises(ValueError, match=r"StreamsConfig\.centres"):
        StreamsConfig(centres="images")
