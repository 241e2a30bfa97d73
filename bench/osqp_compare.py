#!/usr/bin/env python3
"""OSQP side by side with the guard's Plan-B QP (issue 14, item 5; BENCHMARKS.md).

The problems are not written twice: the Rust benchmark exports the exact problems its
`qp/{solve,free,active}_n{8,20}` cases solve, in the dense form of the fast path
(`guard::step_response_qp::DenseQp`: min 1/2 u'Hu + c'u s.t. lower <= A u <= upper), with its
own answers and times per call:

    cargo bench -p guard --bench core -- --export-qp /tmp/qp_problems.json

This script (run without a file it runs that command itself) solves the same sequence with
OSQP, updating only what changes per call (c and the first row's bounds), warm started from
the previous call as the guard's active set is, in two settings: eps 1e-3 (OSQP's default) and
eps 1e-6 with polishing. Like the Rust figures, each sequence is solved twice and the second
pass is timed. Per call it reports the wall time of `update` + `solve` from Python (what a
Python caller pays) and OSQP's own `solve_time` (the C solve alone), and the largest
difference to the Rust answer.

Set up (versions pinned in bench/requirements.txt):

    python3 -m venv /tmp/osqp-venv
    /tmp/osqp-venv/bin/pip install -r bench/requirements.txt
    /tmp/osqp-venv/bin/python bench/osqp_compare.py [--problems FILE] [--markdown]
"""

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import osqp
import scipy
import scipy.sparse as sp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SETTINGS = {
    "eps 1e-3, warm start": dict(eps_abs=1e-3, eps_rel=1e-3, polishing=False),
    "eps 1e-6 + polish, warm start": dict(eps_abs=1e-6, eps_rel=1e-6, polishing=True),
}


def export(path):
    cmd = ["cargo", "bench", "-p", "guard", "--bench", "core", "--", "--export-qp", path]
    print("running:", " ".join(cmd), file=sys.stderr)
    subprocess.run(cmd, cwd=ROOT, check=True)


@contextlib.contextmanager
def quiet_stdout():
    """OSQP's C code prints "Polishing not needed ..." even with verbose=False."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


def percentile(values, q):
    return float(np.percentile(np.asarray(values), q, method="nearest"))


def run_case(case, settings):
    n = case["horizon"]
    h = np.asarray(case["hessian"], dtype=float).reshape(n, n)
    a = np.asarray(case["constraints"], dtype=float).reshape(2 * n - 1, n)
    lower = np.asarray(case["lower"], dtype=float)
    upper = np.asarray(case["upper"], dtype=float)
    calls = case["calls"]
    linear = [np.asarray(c["linear"], dtype=float) for c in calls]
    first = [(c["first_lower"], c["first_upper"]) for c in calls]
    rust = [np.asarray(c["solution"], dtype=float) for c in calls]

    solver = osqp.OSQP()
    with quiet_stdout():
        solver.setup(
            sp.triu(sp.csc_matrix(h), format="csc"),
            linear[0],
            sp.csc_matrix(a),
            lower.copy(),
            upper.copy(),
            verbose=False,
            warm_starting=True,
            **settings,
        )
    wall_ns, solve_s, max_diff, not_solved = [], [], 0.0, 0
    lo, hi = lower.copy(), upper.copy()
    with quiet_stdout():
        for timed in (False, True):
            for c, (l0, u0), x_rust in zip(linear, first, rust):
                lo[0], hi[0] = l0, u0
                t0 = time.perf_counter_ns()
                solver.update(q=c, l=lo, u=hi)
                res = solver.solve()
                t1 = time.perf_counter_ns()
                if not timed:
                    continue
                wall_ns.append(t1 - t0)
                solve_s.append(res.info.solve_time)
                if res.info.status_val != osqp.constant("OSQP_SOLVED"):
                    not_solved += 1
                max_diff = max(max_diff, float(np.max(np.abs(res.x - x_rust))))
    return {
        "wall_median_us": percentile(wall_ns, 50) * 1e-3,
        "wall_p99_us": percentile(wall_ns, 99) * 1e-3,
        "solve_median_us": percentile(solve_s, 50) * 1e6,
        "solve_p99_us": percentile(solve_s, 99) * 1e6,
        "max_diff_rad": max_diff,
        "not_solved": not_solved,
        "calls": len(calls),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", help="JSON from --export-qp (default: export now)")
    ap.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = ap.parse_args()

    path = args.problems
    if path is None:
        path = os.path.join(tempfile.mkdtemp(prefix="osqp_compare_"), "qp_problems.json")
        export(path)
    with open(path) as f:
        doc = json.load(f)

    print(
        f"osqp {osqp.__version__}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"python {sys.version.split()[0]}; problems from `{doc['source']}`; "
        f"1-minute load average {os.getloadavg()[0]:.1f}"
    )
    rows = []
    for case in doc["cases"]:
        rust_ns = case["rust_time_ns"]
        active = sum(1 for c in case["calls"] if c["active_bounds"] > 0)
        row = {
            "case": case["name"],
            "calls": len(case["calls"]),
            "with_bounds_active": active,
            "rust_median_us": percentile(rust_ns, 50) * 1e-3,
            "rust_p99_us": percentile(rust_ns, 99) * 1e-3,
        }
        for label, settings in SETTINGS.items():
            row[label] = run_case(case, settings)
        rows.append(row)

    if args.markdown:
        labels = list(SETTINGS)
        head = "| case | calls (bound active) | this project: median / p99 |"
        rule = "| --- | ---: | ---: |"
        for label in labels:
            head += f" OSQP {label}: median / p99, Python call (C solve) | max diff |"
            rule += " ---: | ---: |"
        print(head)
        print(rule)
        for r in rows:
            line = (
                f"| qp/{r['case']} | {r['calls']} ({r['with_bounds_active']}) | "
                f"{r['rust_median_us']:.2f} / {r['rust_p99_us']:.2f} us |"
            )
            for label in labels:
                o = r[label]
                flag = f", {o['not_solved']} not solved" if o["not_solved"] else ""
                line += (
                    f" {o['wall_median_us']:.1f} / {o['wall_p99_us']:.1f} us "
                    f"({o['solve_median_us']:.1f} / {o['solve_p99_us']:.1f} us){flag} |"
                    f" {o['max_diff_rad']:.1e} rad |"
                )
            print(line)
    else:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
