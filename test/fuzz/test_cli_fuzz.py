"""Fuzz the command line in process: malformed inputs of every kind through ``main``.

The committed corpus (``test/data/fuzz/cli/``, one case per kind) and
:data:`N_GENERATED` more seeded cases (``corpus.generate``) run through
``stent_instantiation.cli.main.main`` with stdout and stderr captured (file descriptors
included). Per kind, every case must meet its expectation (``corpus.verdict``): nothing
escapes ``main``, no traceback, bad input exits 2 with one line naming the file (or
option, or output path), well-formed input exits 0 or 2, controls exit 0. Each call runs
under a 10 s timer and an address-space limit of 1 GiB above what the process uses, so a
decompression bomb or a hang fails its kind instead of the machine.

Files in ``test/data/fuzz/`` that are not part of this corpus (other tests' repro files)
are run by their suffix (``.json``: ``solve --markers``; ``.yaml``: ``design show``;
``.png``: ``detect``) as well-formed input. ``bench/fuzz_cli.py`` runs the same cases one
subprocess each, with hard limits.
"""

from __future__ import annotations

import contextlib
import resource
import signal
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import pytest
from corpus import CORPUS_DIR, KINDS, generate, read_corpus, verdict
from corpus_content import INPUT, FuzzCase

from stent_instantiation.cli.main import main

#: Generated cases added to the committed corpus (about 4 more per kind).
N_GENERATED = 260
#: Seed of the generated cases (the committed corpus is seed 0).
SEED = 1
#: Per-call limits: wall time (s) and address space above the current size (bytes).
CALL_SECONDS = 10.0
CALL_EXTRA_BYTES = 1 << 30

FUZZ_DIR = CORPUS_DIR.parent


class CallTimeout(BaseException):
    """A call ran past :data:`CALL_SECONDS` (a BaseException: ``main`` must not catch it)."""


def _address_space_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


@contextlib.contextmanager
def call_limits() -> Iterator[None]:
    """The per-call timer and address-space limit, both undone afterwards."""

    def expire(signum: int, frame: object) -> None:
        raise CallTimeout

    previous = signal.signal(signal.SIGALRM, expire)
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _address_space_bytes() + CALL_EXTRA_BYTES
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    signal.setitimer(signal.ITIMER_REAL, CALL_SECONDS)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def run_case(case: FuzzCase, folder: Path, capfd: pytest.CaptureFixture[str]) -> list[str]:
    """Run ``case`` through ``main`` in ``folder``; its problems (``corpus.verdict``)."""
    argv, names = case.materialise(folder)
    capfd.readouterr()
    status: int | None
    escaped = ""
    try:
        with call_limits():
            status = main(argv)
    except CallTimeout:
        status, escaped = None, f"ran past {CALL_SECONDS:g} s"
    except BaseException as exc:  # what escapes main is the finding
        status, escaped = None, f"{type(exc).__name__} escaped main: {exc!s:.200}"
    err = capfd.readouterr().err
    problems = verdict(case, names, status, err)
    if escaped:
        problems.insert(0, escaped)
    if problems and err.strip():
        problems.append(f"stderr: {err.strip().splitlines()[-1][:300]}")
    return problems


@pytest.fixture(scope="module")
def cases_by_kind() -> dict[str, list[FuzzCase]]:
    by_kind: dict[str, list[FuzzCase]] = defaultdict(list)
    for case in [*read_corpus(), *generate(N_GENERATED, SEED)]:
        by_kind[case.kind].append(case)
    return by_kind


def test_the_committed_corpus_is_the_generators() -> None:
    """The committed corpus is what ``python test/fuzz/corpus.py`` writes (same bytes)."""
    from corpus import representative

    committed = {c.case_id: c for c in read_corpus()}
    made = {c.case_id: c for c in representative()}
    assert committed.keys() == made.keys()
    for case_id, case in made.items():
        assert committed[case_id].files == case.files, case_id
        assert committed[case_id].argv == case.argv, case_id


@pytest.mark.parametrize("kind", list(KINDS))
def test_kind(kind: str, cases_by_kind, tmp_path: Path, capfd) -> None:
    cases = cases_by_kind[kind]
    assert cases, f"no case of kind {kind}"
    failures = []
    for case in cases:
        problems = run_case(case, tmp_path / case.case_id, capfd)
        if problems:
            failures.append(f"{case.case_id} ({' '.join(case.argv)[:120]}): {'; '.join(problems)}")
    assert not failures, "\n".join(failures)


def _foreign_files() -> list[Path]:
    return sorted(
        p
        for p in FUZZ_DIR.glob("*")
        if p.is_file() and p.suffix in (".json", ".yaml", ".yml", ".png") and p.name != "README.md"
    )


@pytest.mark.parametrize("path", _foreign_files(), ids=lambda p: p.name)
def test_other_fuzz_files(path: Path, tmp_path: Path, capfd) -> None:
    name = "input" + path.suffix
    if path.suffix == ".json":
        argv = ("solve", "--design", "fenestrated", "--markers", "{file:" + name + "}")
        argv = (*argv, "--out", "{tmp}/r.json")
    elif path.suffix == ".png":
        argv = ("detect", "{file:" + name + "}")
    else:
        argv = ("design", "show", "{file:" + name + "}")
    case = FuzzCase("foreign", argv, {name: path.read_bytes()}, INPUT, (name,), path.name)
    assert run_case(case, tmp_path, capfd) == []


# ---------------------------------------------------------------------- the harness can fail


def test_verdict_flags_each_broken_promise() -> None:
    bad = FuzzCase("k", ("design", "show", "{file:d.yaml}"), {"d.yaml": b""}, "bad", ("d.yaml",))
    ok_line = "stent-instantiation: error: /t/d.yaml: must be a mapping\n"
    assert verdict(bad, ["d.yaml"], 2, ok_line) == []
    assert verdict(bad, ["d.yaml"], 0, "") == ["exit status 0, expected 2"]
    assert verdict(bad, ["d.yaml"], 2, ok_line + "libpng warning\n") == ["2 lines on stderr"]
    assert verdict(bad, ["d.yaml"], 2, "error: bad\n") == ["the message names none of ['d.yaml']"]
    assert "traceback" in verdict(bad, ["d.yaml"], 1, "Traceback (most recent call last):\n")
    well_formed = FuzzCase("k", bad.argv, bad.files, INPUT, bad.names)
    assert verdict(well_formed, ["d.yaml"], 0, "") == []
    assert verdict(well_formed, ["d.yaml"], 1, "internal error\n") == [
        "exit status 1, expected 0 or 2"
    ]
    control = FuzzCase("k", bad.argv, bad.files, "ok", bad.names)
    assert verdict(control, ["d.yaml"], 2, ok_line) == ["exit status 2, expected 0"]


def test_run_case_reports_escapes_and_hangs(monkeypatch, tmp_path: Path, capfd) -> None:
    import time

    import test_cli_fuzz as harness

    case = FuzzCase("k", ("design", "list"), {}, "ok")

    def escapes(argv):
        raise RuntimeError("boom")

    monkeypatch.setattr(harness, "main", escapes)
    assert run_case(case, tmp_path / "a", capfd)[0] == "RuntimeError escaped main: boom"

    def hangs(argv):
        time.sleep(5)
        return 0

    monkeypatch.setattr(harness, "main", hangs)
    monkeypatch.setattr(harness, "CALL_SECONDS", 0.2)
    start = time.monotonic()
    assert run_case(case, tmp_path / "b", capfd)[0] == "ran past 0.2 s"
    assert time.monotonic() - start < 2
