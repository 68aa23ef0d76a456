"""``bench_batch.py`` on two source trees in turns: ``simulate_many`` against the bare loop, A/B.

Reproduce (from the repository root)::

    git worktree add /tmp/base-22a 01a0c8c           # the tree to compare against
    python bench/ab_batch.py --base /tmp/base-22a/src
    python bench/ab_batch.py --base /tmp/base-22a/src --rounds 5 --write-doc

Each round runs ``bench/bench_batch.py`` (this tree's script: the same starts, the same bare
loop) once with ``PYTHONPATH`` at ``--base`` and once at this tree's ``src``, in an order that
alternates from round to round; each run reports its own ratio ``simulate_many / bare loop``
(throughput, medians of its repeats).  Reported per tree and case: the median of the rounds'
ratios, their smallest and largest, and the median ``simulate_many`` throughput; then, from
``bench_batch.py --split``, the same for the starts infeasible at once and the rest apart
(ratios of the smallest times of the turns, and chmpc's time beyond the bare loop per
start: where the remaining gap is).  The load
average is read before and after.  ``--write-doc`` writes the table into ``bench/README.md``
between the markers ``<!-- ab_batch:start -->`` and ``<!-- ab_batch:end -->``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
README = HERE / "README.md"
START, END = "<!-- ab_batch:start -->", "<!-- ab_batch:end -->"


def _run(src: Path, K: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "batch.json"
        env = dict(os.environ, PYTHONPATH=str(src))
        cmd = [sys.executable, str(HERE / "bench_batch.py"), "--K", str(K)]
        cmd += ["--repeats", str(repeats), "--json", str(out), "--split"]
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        return json.loads(out.read_text(encoding="utf-8"))


def _table(runs: dict[str, list[dict]], labels: dict[str, str]) -> list[str]:
    med = statistics.median
    lines = [
        "| case | tree | `simulate_many` | ratio to the bare loop: median | smallest | largest |",
        "|---|---|---|---|---|---|",
    ]
    cases = [(c["N"], c["M"]) for c in runs["this"][0]["cases"]]
    for i, (N, M) in enumerate(cases):
        for tree in ("base", "this"):
            ratios = [r["cases"][i]["throughput_ratio"]["bare formed"] for r in runs[tree]]
            speed = med(r["cases"][i]["solves_per_s"]["simulate_many"] for r in runs[tree])
            lines.append(
                f"| N = {N}, M = {M} | {labels[tree]} | {speed:.0f} solves/s | {med(ratios):.3f}x"
                f" | {min(ratios):.3f}x | {max(ratios):.3f}x |"
            )
    lines += [
        "",
        "| case | tree | part | starts | ratio (smallest times): median of rounds"
        " | chmpc beyond the bare loop, per start | the bare loop, per start |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, (N, M) in enumerate(cases):
        for tree in ("base", "this"):
            for part in runs[tree][0]["cases"][i].get("split", {}):
                ps = [r["cases"][i]["split"][part] for r in runs[tree]]
                lines.append(
                    f"| N = {N}, M = {M} | {labels[tree]} | {part} | {ps[0]['starts']}"
                    f" | {med(p['ratio'] for p in ps):.3f}x"
                    f" | {med(p['extra_us_per_start'] for p in ps):.1f} µs"
                    f" | {med(p['bare_us_per_start'] for p in ps):.1f} µs |"
                )
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, type=Path, help="the other tree's src folder")
    ap.add_argument("--rounds", type=int, default=3, help="runs per tree (default 3)")
    ap.add_argument("--K", type=int, default=200, help="starts (default 200)")
    ap.add_argument("--repeats", type=int, default=7, help="repeats per run (default 7)")
    ap.add_argument("--write-doc", action="store_true", help="write the table into README.md")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    runs: dict[str, list[dict]] = {"base": [], "this": []}
    trees = {"base": args.base.resolve(), "this": SRC}
    for r in range(args.rounds):
        for tree in ("base", "this") if r % 2 == 0 else ("this", "base"):
            runs[tree].append(_run(trees[tree], args.K, args.repeats))
            print(f"round {r + 1}: {tree} done", flush=True)
    load1 = os.getloadavg()
    labels = {"base": f"base (`{args.base}`)", "this": "this tree"}
    cmd = (
        f"python bench/ab_batch.py --base {args.base} --rounds {args.rounds}"
        f" --K {args.K} --repeats {args.repeats}"
    )
    loads = (
        f"load average {' '.join(f'{v:.2f}' for v in load0)} before,"
        f" {' '.join(f'{v:.2f}' for v in load1)} after"
    )
    text = [
        f"`{cmd}` ({os.cpu_count()} cores, {loads}; target >= 0.9x):",
        "",
        *_table(runs, labels),
    ]
    print("\n".join(text))
    if args.write_doc:
        doc = README.read_text(encoding="utf-8")
        a, b = doc.index(START) + len(START), doc.index(END)
        README.write_text(doc[:a] + "\n" + "\n".join(text) + "\n" + doc[b:], encoding="utf-8")
        print(f"written to {README}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
