"""Malformed inputs for the ``stent-instantiation`` command line: a seeded generator.

The cases (:class:`~corpus_content.FuzzCase`: a command line, its files, what a correct
command line does with it) come in kinds (:data:`KINDS`: markers JSON, design and C-arm
YAML in ``corpus_text``; images, models, options and output paths in ``corpus_files``).
:func:`generate` makes ``n`` cases, cycling through the kinds with a generator seeded by
``(seed, i, kind)``: the same arguments give the same bytes. :func:`representative` is one
case of every kind, the committed corpus of ``test/data/fuzz/cli/`` (:func:`write_corpus`,
:func:`read_corpus`); ``python test/fuzz/corpus.py`` rewrites it.

Used by ``test/fuzz/test_cli_fuzz.py`` (in process) and ``bench/fuzz_cli.py`` (one
subprocess per case, with time and memory limits).
"""

from __future__ import annotations

import json
import random
import sys
from collections.abc import Callable
from pathlib import Path

from corpus_content import BAD, INPUT, OK, FuzzCase
from corpus_files import FILE_KINDS
from corpus_text import TEXT_KINDS

#: The committed corpus (one case per kind) and its manifest.
CORPUS_DIR = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "cli"
MANIFEST = "manifest.json"
#: The largest file written to the committed corpus (bytes); larger kinds stay generated.
COMMIT_BYTES = 64 * 1024

#: Kind -> generator (``random.Random`` -> case), in the cycling order.
KINDS: dict[str, Callable[[random.Random], FuzzCase]] = {**TEXT_KINDS, **FILE_KINDS}


def make_case(kind: str, seed: int, index: int = 0) -> FuzzCase:
    """The case of ``kind`` drawn with ``random.Random(f"{seed}/{index}/{kind}")``."""
    case = KINDS[kind](random.Random(f"{seed}/{index}/{kind}"))
    return FuzzCase(
        case.kind, case.argv, case.files, case.expect, case.names, f"{index:05d}-{kind}"
    )


def generate(n: int, seed: int = 0) -> list[FuzzCase]:
    """``n`` cases cycling through :data:`KINDS` (case ``i`` is of kind ``i % len(KINDS)``)."""
    kinds = list(KINDS)
    return [make_case(kinds[i % len(kinds)], seed, i) for i in range(n)]


def representative() -> list[FuzzCase]:
    """One case of every kind whose files are at most :data:`COMMIT_BYTES` each (seed 0)."""
    out = []
    for i, kind in enumerate(KINDS):
        for attempt in range(8):
            case = make_case(kind, 0, 1000 * attempt + i)
            if all(len(v) <= COMMIT_BYTES for v in case.files.values()):
                out.append(case)
                break
    return out


def verdict(case: FuzzCase, names: list[str], status: int | None, stderr: str) -> list[str]:
    """What is wrong with one run of ``case`` (empty: nothing).

    Args:
        case: the case run.
        names: its ``names``, filled in (:meth:`FuzzCase.materialise`).
        status: the exit status (None: it did not end, or raised out of ``main``).
        stderr: what it wrote on stderr.

    Returns:
        Problems: a traceback, an unexpected exit status (see ``corpus_content``), more
        than one line on stderr (unless ``--debug`` was given), an exit-2 message naming
        none of ``names``.
    """
    problems = []
    debug = "--debug" in case.argv  # tracebacks and diagnostics asked for
    if "Traceback (most recent call last)" in stderr and not debug:
        problems.append("traceback")
    expected = {BAD: {2}, INPUT: {0, 2}, OK: {0}}[case.expect]
    if status not in expected:
        problems.append(f"exit status {status}, expected {' or '.join(map(str, expected))}")
    lines = [line for line in stderr.splitlines() if line.strip()]
    if len(lines) > 1 and not debug:
        problems.append(f"{len(lines)} lines on stderr")
    if status == 2 and not any(n in stderr for n in names):
        problems.append(f"the message names none of {names}")
    return problems


def write_corpus(folder: Path = CORPUS_DIR, cases: list[FuzzCase] | None = None) -> None:
    """Write ``cases`` (default :func:`representative`) and their manifest into ``folder``.

    The files of the manifest already there are removed first (no other file is).
    """
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / MANIFEST).is_file():
        for e in json.loads((folder / MANIFEST).read_text()):
            for stored in e["files"].values():
                (folder / stored).unlink(missing_ok=True)
    entries = []
    for case in cases if cases is not None else representative():
        files = {}
        for name, content in case.files.items():
            stored = f"{case.case_id}__{name.rstrip('/')}" + ("/" if name.endswith("/") else "")
            if not name.endswith("/"):
                (folder / stored).write_bytes(content)
            files[name] = stored
        entries.append(
            {
                "id": case.case_id,
                "kind": case.kind,
                "argv": list(case.argv),
                "files": files,
                "expect": case.expect,
                "names": list(case.names),
            }
        )
    (folder / MANIFEST).write_text(json.dumps(entries, indent=1) + "\n")


def read_corpus(folder: Path = CORPUS_DIR) -> list[FuzzCase]:
    """The cases of a corpus written by :func:`write_corpus`."""
    entries = json.loads((folder / MANIFEST).read_text())
    cases = []
    for e in entries:
        files = {
            name: b"" if name.endswith("/") else (folder / stored).read_bytes()
            for name, stored in e["files"].items()
        }
        cases.append(
            FuzzCase(e["kind"], tuple(e["argv"]), files, e["expect"], tuple(e["names"]), e["id"])
        )
    return cases


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else CORPUS_DIR
    chosen = representative()
    write_corpus(target, chosen)
    print(f"wrote {len(chosen)} cases to {target}", file=sys.stderr)
