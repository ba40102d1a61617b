"""Benchmark: RPnP (stent_instantiation.pose) against OpenCV's PnP solvers (and PoseLib).

Prints Markdown tables (docs/pose.md pastes them):

* accuracy against pixel noise for generic point sets and stent-marker sets: median and
  90th percentile rotation error (degrees), median relative translation error, failure
  rate (rotation error > 10°, or no pose);
* the acceptance targets of the RPnP issue, each marked met / NOT met;
* single-call median time (µs) per method (the methods interleaved call by call);
* batched RPnP throughput at n = 5 beside a Python loop of cv2 SQPnP on the same problems
  (best of ``--repeats``, interleaved);
* failure rate against marker-set non-planarity for unconstrained random marker sets.

Problem sets (all random draws from ``--seed``):

* ``generic`` — Li et al.'s (2012) set-up: points uniform in [-2, 2]² × [4, 8] in the
  camera frame, f = 800 px, 640 × 480 image, random object orientation.
* ``stent`` — n markers on a cylinder (radius 5-15 mm), evenly spread in angle with
  ±90°/n jitter, heights uniform in 0-20 mm, random orientation, 700-800 mm from the
  source, f = 3700 px, 512 × 512 image. Like a marker pattern designed for pose
  estimation, a set is redrawn unless its markers lie at least ``--min-nonplanarity-mm``
  (default 2 mm) RMS off their best-fit plane; the last table shows why.

Pixel noise is isotropic Gaussian with standard deviation sigma (px) on both
coordinates. RPnP gets normalised coordinates ``(uv - c) / f``; OpenCV and PoseLib get the
pixels and K. Run: ``.venv/bin/python bench/pnp.py --seed 0``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stent_instantiation.pose import (
    rotation_error_rad,
    rpnp,
    rpnp_batch,
    translation_error,
)

try:  # optional comparison, never a dependency of the package
    import poselib  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the environment
    poselib = None

FAIL_DEG = 10.0
SETUPS = {
    "generic": {"f": 800.0, "size": (640, 480)},
    "stent": {"f": 3700.0, "size": (512, 512)},
}

Solver = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


# ----------------------------------------------------------------------------- problems


def random_rotations(rng: np.random.Generator, k: int) -> np.ndarray:
    """``(k, 3, 3)`` uniform random rotations (normalised Gaussian quaternions)."""
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def nonplanarity_mm(P: np.ndarray) -> np.ndarray:
    """``(k,)`` RMS distance of each set's points from their best-fit plane."""
    c = P - P.mean(axis=1, keepdims=True)
    return np.linalg.svd(c, compute_uv=False)[:, 2] / np.sqrt(P.shape[1])


def stent_markers(rng: np.random.Generator, k: int, n: int) -> np.ndarray:
    """``(k, n, 3)`` marker positions (mm) on cylinders, segment frame, no plane test."""
    r = rng.uniform(5, 15, (k, 1))
    theta = rng.uniform(0, 2 * np.pi, (k, 1)) + 2 * np.pi * np.arange(n) / n
    theta = theta + rng.uniform(-np.pi / (2 * n), np.pi / (2 * n), (k, n))
    h = rng.uniform(0, 20, (k, n)) - 10.0
    return np.stack([r * np.cos(theta), r * np.sin(theta), h], -1)


def make_problems(
    kind: str, rng: np.random.Generator, k: int, n: int, min_nonplanarity_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Object points (k, n, 3), exact pixels (k, n, 2), true R (k, 3, 3), t (k, 3)."""
    f = SETUPS[kind]["f"]
    w, h = SETUPS[kind]["size"]
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    if kind == "generic":
        X = np.stack(
            [rng.uniform(-2, 2, (k, n)), rng.uniform(-2, 2, (k, n)), rng.uniform(4, 8, (k, n))],
            -1,
        )
        R = random_rotations(rng, k)
        t = X.mean(axis=1)
        P = np.einsum("kji,knj->kni", R, X - t[:, None, :])
    else:
        chunks: list[np.ndarray] = []
        have = 0
        while have < k:
            cand = stent_markers(rng, 2 * k, n)
            cand = cand[nonplanarity_mm(cand) >= min_nonplanarity_mm]
            chunks.append(cand)
            have += len(cand)
        P = np.concatenate(chunks)[:k]
        R = random_rotations(rng, k)
        lateral = rng.uniform(-100.0, 100.0, (k, 2)) / f  # centre within ±100 px
        d = np.hstack([lateral, np.ones((k, 1))])
        t = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(700, 800, (k, 1))
        X = np.einsum("kij,knj->kni", R, P) + t[:, None, :]
    uv = X[..., :2] / X[..., 2:3] * f + c
    return P, uv, R, t


def camera_matrix(kind: str) -> np.ndarray:
    f = SETUPS[kind]["f"]
    w, h = SETUPS[kind]["size"]
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- solvers


def _cv2_solver(flag: int) -> Solver:
    def solve(P: np.ndarray, uv: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ok, rvec, tvec = cv2.solvePnP(P, uv, K, None, flags=flag)
        if not ok:
            raise RuntimeError("solvePnP failed")
        return cv2.Rodrigues(rvec)[0], tvec.ravel()

    return solve


def _rpnp_solver(refine: bool) -> Solver:
    def solve(P: np.ndarray, uv: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = (uv - K[:2, 2]) / K[0, 0]
        return rpnp(P, xy, refine=refine)

    return solve


def _poselib_solver() -> Solver:
    ransac = {"max_reproj_error": 1.0e4, "min_iterations": 20, "max_iterations": 20}

    def solve(P: np.ndarray, uv: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cam = {"model": "PINHOLE", "width": 0, "height": 0}
        cam["params"] = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
        pose, _ = poselib.estimate_absolute_pose(uv, P, cam, ransac, {})
        return np.asarray(pose.R), np.asarray(pose.t)

    return solve


def methods() -> dict[str, Solver]:
    out = {
        "RPnP": _rpnp_solver(True),
        "RPnP (paper, no GN)": _rpnp_solver(False),
        "cv2 SQPnP": _cv2_solver(cv2.SOLVEPNP_SQPNP),
        "cv2 EPnP": _cv2_solver(cv2.SOLVEPNP_EPNP),
        "cv2 ITERATIVE": _cv2_solver(cv2.SOLVEPNP_ITERATIVE),
    }
    if poselib is not None:
        out["PoseLib"] = _poselib_solver()
    return out


def solve_all(
    name: str, solver: Solver, P: np.ndarray, uv: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Poses of every problem (NaN where the method fails)."""
    k = len(P)
    if name.startswith("RPnP"):  # vectorised path; identical to rpnp() (tested)
        res = rpnp_batch(P, (uv - K[:2, 2]) / K[0, 0], refine=name == "RPnP")
        return res.R, res.t
    R = np.full((k, 3, 3), np.nan)
    t = np.full((k, 3), np.nan)
    for b in range(k):
        try:
            R[b], t[b] = solver(P[b], uv[b], K)
        except (cv2.error, RuntimeError, ValueError):
            pass
    return R, t


def stats(R: np.ndarray, t: np.ndarray, R_true: np.ndarray, t_true: np.ndarray) -> dict:
    rot = np.degrees(rotation_error_rad(R, R_true))
    _, rel = translation_error(t, t_true)
    failed = ~(rot <= FAIL_DEG)  # NaN (no pose) counts as a failure
    good = np.where(np.isfinite(rot), rot, np.inf)  # no pose: infinitely wrong
    return {
        "median": float(np.median(good)),
        "p90": float(np.percentile(good, 90, method="higher")),
        "trel": float(np.median(np.where(np.isfinite(rel), rel, np.inf))),
        "fail": float(failed.mean()),
        "fails": int(failed.sum()),
    }


# ----------------------------------------------------------------------------- tables


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def fmt(x: float, digits: int = 3) -> str:
    if not np.isfinite(x):
        return "∞"
    if x != 0 and (abs(x) < 10 ** (-digits + 1) or abs(x) >= 1e4):
        return f"{x:.2e}"
    return f"{x:.{digits}f}"


def accuracy(args: argparse.Namespace, meths: dict[str, Solver]) -> dict:
    results: dict = {}
    for ki, kind in enumerate(("generic", "stent")):
        K = camera_matrix(kind)
        for n in args.n:
            # One problem set per (kind, n), the same for every noise level.
            rng = np.random.default_rng([args.seed, ki, n])
            P, uv, R, t = make_problems(kind, rng, args.trials, n, args.min_nonplanarity_mm)
            for sigma in args.sigma:
                noise = np.random.default_rng([args.seed, ki, n, round(sigma * 1000)])
                uv_noisy = uv + noise.normal(0.0, sigma, uv.shape)
                for name, solver in meths.items():
                    Re, te = solve_all(name, solver, P, uv_noisy, K)
                    results[kind, n, sigma, name] = stats(Re, te, R, t)
    return results


def print_accuracy(args: argparse.Namespace, meths: dict[str, Solver], results: dict) -> None:
    metrics = [
        ("median", "median rotation error (°)", 3),
        ("p90", "90th percentile rotation error (°)", 3),
        ("trel", "median relative translation error", 4),
        ("fail", "failure rate (rotation error > 10° or no pose)", 3),
    ]
    for kind in ("generic", "stent"):
        print(f"\n### {kind} point sets ({args.trials} problems per cell)\n")
        for key, title, digits in metrics:
            print(f"**{title}**\n")
            rows = []
            for n in args.n:
                for sigma in args.sigma:
                    row = [str(n), f"{sigma:g}"]
                    for name in meths:
                        v = results[kind, n, sigma, name][key]
                        row.append(f"{100 * v:.1f} %" if key == "fail" else fmt(v, digits))
                    rows.append(row)
            print(md_table(["n", "σ (px)", *meths], rows))
            print()


def timing(args: argparse.Namespace, meths: dict[str, Solver]) -> dict:
    """Median single-call time (µs) per method; the methods interleaved call by call."""
    out: dict = {}
    K = camera_matrix("stent")
    for n in args.n:
        rng = np.random.default_rng([args.seed, n, 7])
        P, uv, _, _ = make_problems("stent", rng, args.timing_calls, n, args.min_nonplanarity_mm)
        uv = uv + rng.normal(0.0, 0.5, uv.shape)
        times: dict[str, list[float]] = {name: [] for name in meths}
        for b in range(len(P)):
            for name, solver in meths.items():
                t0 = time.perf_counter()
                try:
                    solver(P[b], uv[b], K)
                except (cv2.error, RuntimeError, ValueError):
                    pass
                times[name].append(time.perf_counter() - t0)
        for name in meths:
            out[n, name] = 1e6 * float(np.median(times[name]))
    return out


def throughput(args: argparse.Namespace) -> dict:
    """Problems/s at n = 5: best of ``--repeats``, the three runs interleaved per repeat."""
    out: dict = {}
    K = camera_matrix("stent")
    for B in args.batch:
        rng = np.random.default_rng([args.seed, B, 11])
        P, uv, _, _ = make_problems("stent", rng, B, 5, args.min_nonplanarity_mm)
        uv = uv + rng.normal(0.0, 0.5, uv.shape)
        xy = (uv - K[:2, 2]) / K[0, 0]
        best = {True: np.inf, False: np.inf, "sqpnp": np.inf}
        for _ in range(args.repeats):
            for refine in (True, False):
                t0 = time.perf_counter()
                rpnp_batch(P, xy, refine=refine)
                best[refine] = min(best[refine], time.perf_counter() - t0)
            t0 = time.perf_counter()
            for b in range(B):
                cv2.solvePnP(P[b], uv[b], K, None, flags=cv2.SOLVEPNP_SQPNP)
            best["sqpnp"] = min(best["sqpnp"], time.perf_counter() - t0)
        for refine in (True, False):
            out[B, "rpnp", refine] = B / best[refine]
        out[B, "sqpnp"] = B / best["sqpnp"]
    return out


def planarity_analysis(args: argparse.Namespace) -> list[list[str]]:
    """Failure counts against non-planarity of unconstrained random marker sets."""
    K = camera_matrix("stent")
    f = SETUPS["stent"]["f"]
    edges = [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, np.inf]
    rows = []
    sq = _cv2_solver(cv2.SOLVEPNP_SQPNP)
    for n in (4, 5):
        rng = np.random.default_rng([args.seed, n, 13])
        P, uv, R, _ = make_problems("stent", rng, args.analysis_trials, n, 0.0)
        uv = uv + rng.normal(0.0, 1.0, uv.shape)
        res = rpnp_batch(P, (uv - K[:2, 2]) / f)
        e_ours = np.degrees(rotation_error_rad(res.R, R))
        e_sq = np.degrees(rotation_error_rad(solve_all("sq", sq, P, uv, K)[0], R))
        npl = nonplanarity_mm(P)
        for lo, hi in itertools.pairwise(edges):
            sel = (npl >= lo) & (npl < hi)
            label = f"[{lo:g}, {hi:g})" if np.isfinite(hi) else f">= {lo:g}"
            rows.append(
                [
                    str(n),
                    label,
                    str(int(sel.sum())),
                    str(int((~(e_ours[sel] <= FAIL_DEG)).sum())),
                    str(int((~(e_sq[sel] <= FAIL_DEG)).sum())),
                ]
            )
    return rows


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    ap.add_argument("--trials", type=int, default=1000, help="problems per accuracy cell")
    ap.add_argument("--n", type=int, nargs="+", default=[4, 5, 6, 10], help="point counts")
    ap.add_argument(
        "--sigma", type=float, nargs="+", default=[0.0, 0.25, 0.5, 1.0, 2.0], help="noise, px"
    )
    ap.add_argument("--timing-calls", type=int, default=300, help="calls per timing cell")
    ap.add_argument(
        "--batch", type=int, nargs="+", default=[256, 1024], help="batch sizes, throughput"
    )
    ap.add_argument("--repeats", type=int, default=5, help="best-of repeats for throughput")
    ap.add_argument(
        "--analysis-trials", type=int, default=20000, help="problems per n, planarity table"
    )
    ap.add_argument(
        "--min-nonplanarity-mm",
        type=float,
        default=2.0,
        help="stent sets: least RMS distance of the markers from their best-fit plane",
    )
    ap.add_argument("--no-poselib", action="store_true", help="skip PoseLib even if present")
    return ap.parse_args(argv)


def print_header() -> None:
    print("## PnP benchmark\n")
    print(f"command: `{' '.join(['.venv/bin/python', 'bench/pnp.py', *sys.argv[1:]])}`  ")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()}, "
        f"Python {platform.python_version()}, NumPy {np.__version__}, OpenCV {cv2.__version__}"
        + (f", PoseLib {getattr(poselib, '__version__', '?')}" if poselib is not None else "")
        + ", no GPU  "
    )
    print(
        "RPnP = this package's rpnp (with the Gauss-Newton refinement, the default); "
        "'RPnP (paper, no GN)' = refine=False, the published algorithm alone. "
        "cv2 ITERATIVE runs without an initial guess. "
        + (
            "PoseLib = estimate_absolute_pose (20 P3P samples + bundle adjustment, "
            "threshold 1e4 px so that every point is an inlier)."
            if poselib is not None
            else "PoseLib: not installed, skipped."
        )
    )


def print_throughput(args: argparse.Namespace, thr: dict) -> None:
    print("\n### batched throughput at n = 5 (problems/s, best of repeats)\n")
    rows = []
    for B in args.batch:
        r_on, r_off, sq = thr[B, "rpnp", True], thr[B, "rpnp", False], thr[B, "sqpnp"]
        rows.append([str(B), f"{r_on:,.0f}", f"{r_off:,.0f}", f"{sq:,.0f}", f"{r_on / sq:.2f}"])
    header = ["B", "rpnp_batch", "rpnp_batch (no GN)", "cv2 SQPnP loop", "ratio (with GN)"]
    print(md_table(header, rows))


VARIANTS = ("RPnP", "RPnP (paper, no GN)")


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def accuracy_targets(args: argparse.Namespace, results: dict) -> list[list[str]]:
    rows = []
    noisy = [s for s in args.sigma if s > 0]
    if 5 in args.n:
        for s in noisy:
            epnp = results["stent", 5, s, "cv2 EPnP"]["median"]
            sqp = results["stent", 5, s, "cv2 SQPnP"]["median"]
            r1 = [f"stent n=5 σ={s:g}: median rotation error <= cv2 EPnP ({epnp:.3f}°)"]
            r2 = [f"stent n=5 σ={s:g}: median within 15 % of cv2 SQPnP ({sqp:.3f}°)"]
            for v in VARIANTS:
                ours = results["stent", 5, s, v]["median"]
                r1 += [f"{ours:.3f}°", verdict(ours <= epnp)]
                r2 += [
                    f"{ours:.3f}° ({100 * (ours / sqp - 1):+.1f} %)",
                    verdict(ours <= 1.15 * sqp),
                ]
            rows += [r1, r2]
    for kind in ("stent", "generic"):
        for n_min, s_max in ((5, 1.0), (4, 0.5)):
            cells = [
                (n, s)
                for n in args.n
                for s in args.sigma
                if (n >= n_min if n_min == 5 else n == 4) and s <= s_max
            ]
            if not cells:
                continue
            what = "n >= 5, σ <= 1 px" if n_min == 5 else "n = 4, σ <= 0.5 px"
            row = [f"{kind}: no failure (> 10°) at {what} ({len(cells) * args.trials} problems)"]
            for v in VARIANTS:
                fails = sum(results[kind, n, s, v]["fails"] for n, s in cells)
                row += [f"{fails} failure{'' if fails == 1 else 's'}", verdict(fails == 0)]
            rows.append(row)
    return rows


#: Issue #17's speed targets: batched throughput at least this multiple of a cv2
#: SQPnP loop, one call at most this multiple of one SQPnP call.
BATCH_SPEEDUP = 2.0
SINGLE_SLOWDOWN = 5.0


def speed_targets(args: argparse.Namespace, tim: dict, thr: dict) -> list[list[str]]:
    rows = []
    for B in args.batch:
        row = [f"batched throughput n=5, B={B} >= {BATCH_SPEEDUP:g} × cv2 SQPnP loop"]
        for refine in (True, False):
            ratio = thr[B, "rpnp", refine] / thr[B, "sqpnp"]
            row += [f"{ratio:.2f} ×", verdict(ratio >= BATCH_SPEEDUP)]
        rows.append(row)
    if 5 in args.n:
        sq = tim[5, "cv2 SQPnP"]
        row = [
            f"single rpnp call (n=5, median) <= {SINGLE_SLOWDOWN:g} × one cv2 SQPnP call"
            f" ({sq:.0f} µs)"
        ]
        for v in VARIANTS:
            us = tim[5, v]
            row += [f"{us:.0f} µs ({us / sq:.2f} ×)", verdict(us <= SINGLE_SLOWDOWN * sq)]
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    global poselib
    if args.no_poselib:
        poselib = None

    meths = methods()
    print_header()
    results = accuracy(args, meths)
    print_accuracy(args, meths, results)

    tim = timing(args, meths)
    print(
        f"\n### single-call median time (µs), stent sets, σ = 0.5 px, {args.timing_calls} calls\n"
    )
    rows = [[str(n), *[f"{tim[n, name]:.0f}" for name in meths]] for n in args.n]
    print(md_table(["n", *meths], rows))

    thr = throughput(args)
    print_throughput(args, thr)

    print("\n### acceptance targets\n")
    print(
        "RPnP = the default (with the Gauss-Newton refinement); the paper's algorithm alone "
        "(refine=False) is shown beside it.\n"
    )
    rows = accuracy_targets(args, results) + speed_targets(args, tim, thr)
    print(md_table(["target", "RPnP", "status", "RPnP (paper, no GN)", "status"], rows))

    if args.analysis_trials > 0:
        print(
            f"\n### failures (> 10°) against marker non-planarity, unconstrained random marker"
            f" sets, σ = 1 px, {args.analysis_trials} problems per n\n"
        )
        print(
            md_table(
                [
                    "n",
                    "RMS distance from best-fit plane (mm)",
                    "problems",
                    "RPnP fails",
                    "cv2 SQPnP fails",
                ],
                planarity_analysis(args),
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
