"""Fuzz run: malformed command lines, one subprocess each, with time and memory limits.

Usage: .venv/bin/python bench/fuzz_cli.py [--n N] [--seed S] [--jobs J] [--timeout SECONDS]
    [--memory-mib MIB] [--no-corpus] [--show K]

Runs the committed fuzz corpus (``test/data/fuzz/cli/``, one case per kind) and ``--n``
generated cases (``test/fuzz/corpus.py``, cycling through every kind, seeded by
``--seed``) as ``python -m stent_instantiation.cli ARGS``, each in a fresh process under a
wall-clock timeout (default 10 s) and an address-space limit (``RLIMIT_AS``, default
1 GiB, set by ``resource.setrlimit`` in ``preexec_fn``). Prints one table:

- calls; tracebacks (``Traceback`` on stderr, without ``--debug``); hangs (past the
  timeout, killed); over-memory (``MemoryError`` / allocation failures on stderr, or
  killed by a signal);
- exit statuses (count per status);
- exit-2 messages of more than one line, exit-2 messages naming no input file (or
  option, or output path) of their case (both without ``--debug``);
- cases not meeting their expectation (``corpus.verdict``), with the kinds they are of.

Then the first ``--show`` failing cases, with their command line and last stderr line.
The Done-when of issue #19 asks for >= 1,000 inputs with 0 tracebacks, 0 hangs and every
exit-2 message one line naming the file. Exit status: 0 when every case meets its
expectation, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test" / "fuzz"))

from corpus import generate, read_corpus, verdict  # noqa: E402
from corpus_content import FuzzCase  # noqa: E402

MEMORY_SIGNS = ("MemoryError", "Failed to allocate", "bad_alloc", "Cannot allocate memory")


@dataclass
class Outcome:
    """One case's run: what it did and what is wrong with it."""

    case: FuzzCase
    argv: list[str]
    names: list[str]
    status: int | None
    stderr: str
    seconds: float
    hang: bool
    problems: list[str]


def _limits(memory_bytes: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))

    return apply


def run_one(case: FuzzCase, folder: Path, timeout_s: float, memory_bytes: int) -> Outcome:
    """Run ``case`` in a subprocess in ``folder`` (removed afterwards)."""
    argv, names = case.materialise(folder)
    command = [sys.executable, "-m", "stent_instantiation.cli", *argv]
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "MALLOC_ARENA_MAX": "2"}
    start = time.perf_counter()
    hang = False
    try:
        done = subprocess.run(
            command,
            cwd=folder,
            env=env,
            capture_output=True,
            timeout=timeout_s,
            preexec_fn=_limits(memory_bytes),
            check=False,
        )
        status: int | None = done.returncode
        stderr = done.stderr.decode("utf-8", errors="replace")
    except subprocess.TimeoutExpired as exc:
        hang, status = True, None
        stderr = (exc.stderr or b"").decode("utf-8", errors="replace")
    seconds = time.perf_counter() - start
    problems = verdict(case, names, status, stderr)
    if hang:
        problems.insert(0, f"ran past {timeout_s:g} s")
    shutil.rmtree(folder, ignore_errors=True)
    return Outcome(case, argv, names, status, stderr, seconds, hang, problems)


def _traceback(o: Outcome) -> bool:
    return "Traceback (most recent call last)" in o.stderr


def _over_memory(o: Outcome) -> bool:
    return (o.status is not None and o.status < 0) or any(s in o.stderr for s in MEMORY_SIGNS)


def table(outcomes: list[Outcome]) -> list[tuple[str, str]]:
    """The rows of the summary table."""
    statuses = Counter("hang" if o.status is None else str(o.status) for o in outcomes)
    quiet = [o for o in outcomes if "--debug" not in o.argv]  # --debug asks for tracebacks
    exit2 = [o for o in quiet if o.status == 2]
    multi = [o for o in exit2 if len([x for x in o.stderr.splitlines() if x.strip()]) > 1]
    unnamed = [o for o in exit2 if not any(n in o.stderr for n in o.names)]
    failed = [o for o in outcomes if o.problems]
    kinds = Counter(o.case.kind for o in failed)
    seconds = sorted(o.seconds for o in outcomes)
    return [
        ("calls", str(len(outcomes))),
        ("kinds", str(len({o.case.kind for o in outcomes}))),
        ("tracebacks (without --debug)", str(sum(_traceback(o) for o in quiet))),
        ("hangs (past the timeout)", str(sum(o.hang for o in outcomes))),
        ("over-memory", str(sum(_over_memory(o) for o in outcomes))),
        ("exit statuses", ", ".join(f"{k}: {v}" for k, v in sorted(statuses.items()))),
        ("exit-2 messages of > 1 line", str(len(multi))),
        ("exit-2 messages naming no file", str(len(unnamed))),
        ("cases not as expected", str(len(failed))),
        ("... of kinds", ", ".join(f"{k} ({v})" for k, v in kinds.most_common()) or "-"),
        ("seconds per call (median, max)", f"{seconds[len(seconds) // 2]:.2f}, {seconds[-1]:.2f}"),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="generated cases (default 1000)")
    parser.add_argument("--seed", type=int, default=2, help="seed of the generated cases")
    parser.add_argument("--jobs", type=int, default=1, help="cases run at the same time")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds per call")
    parser.add_argument("--memory-mib", type=int, default=1024, help="address space per call")
    parser.add_argument("--no-corpus", action="store_true", help="generated cases only")
    parser.add_argument("--show", type=int, default=15, help="failing cases to print")
    args = parser.parse_args()

    cases = ([] if args.no_corpus else read_corpus()) + generate(args.n, args.seed)
    work = Path(tempfile.mkdtemp(prefix="fuzz_cli_"))
    memory = args.memory_mib * 1024 * 1024
    start = time.perf_counter()
    try:
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [
                pool.submit(run_one, c, work / f"{i:05d}", args.timeout, memory)
                for i, c in enumerate(cases)
            ]
            outcomes = [f.result() for f in futures]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rows = table(outcomes)
    width = max(len(k) for k, _ in rows)
    print(
        f"fuzz run: {len(cases)} command lines, {time.perf_counter() - start:.0f} s, "
        f"timeout {args.timeout:g} s, {args.memory_mib} MiB each (seed {args.seed})"
    )
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    failed = [o for o in outcomes if o.problems]
    for o in failed[: args.show]:
        last = o.stderr.strip().splitlines()[-1][:200] if o.stderr.strip() else ""
        print(f"- {o.case.case_id}: {'; '.join(o.problems)}")
        print(f"    {' '.join(o.argv)[:200]}\n    {last}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
