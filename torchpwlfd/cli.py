"""The ``torchpwlfd`` console script: ``demo``, ``table1``, ``bench``.

Output for people goes to stdout (tables, JSON); progress and diagnostics go to stderr. Any
failure prints one clear line and exits non-zero.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Sequence


def _progress(step: str, fraction: float | None = None, *args, **kwargs) -> None:
    text = step if fraction is None else f"[{100 * fraction:5.1f} %] {step}"
    print(f"torchpwlfd: {text}", file=sys.stderr, flush=True)


def _demo(args: argparse.Namespace) -> int:
    from torchpwlfd.demo import run_demo

    begin = time.perf_counter()
    metrics = run_demo(Path(args.out), smoke=args.smoke, progress=True if not args.quiet else False)
    elapsed = time.perf_counter() - begin
    out = Path(args.out)
    print(f"demo finished in {elapsed:.1f} s; wrote {out / 'recording.rrd'}, {out / 'metrics.json'} and figures in {out}")
    print(f"open the recording with: rerun {out / 'recording.rrd'}")
    if args.json:
        print(json.dumps(metrics, indent=2, default=str))
    return 0


def _table1(args: argparse.Namespace) -> int:
    from torchpwlfd.benchmarks.table1 import format_table1, run_table1, summarize, target_failures

    shapes: str | list[str] = "all" if args.shapes == ["all"] else args.shapes
    rows = run_table1(shapes=shapes, methods=args.methods, repeats=args.repeats, seed=args.seed,
                      num_threads=args.threads)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_table1(rows))
        if shapes == "all" or len(shapes) > 1:
            print()
            print(json.dumps(summarize(rows), indent=2))
    failures = target_failures(rows)
    if failures:
        print(f"torchpwlfd: {len(failures)} case(s) miss the pathwise targets", file=sys.stderr)
        return 1 if args.strict else 0
    return 0


def _bench(args: argparse.Namespace) -> int:
    from torchpwlfd.benchmarks.speed import format_speed, run_speed_benchmark

    sections = tuple(args.only.split(",")) if args.only else ("fit", "adapt", "batched", "scaling")
    result = run_speed_benchmark(sections, quick=args.quick)
    print(json.dumps(result, indent=2, default=str) if args.json else format_speed(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchpwlfd", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and diagnostics")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the main job end to end: learn, adapt, IK, PyBullet check, Rerun, figures")
    demo.add_argument("--out", required=True, help="output folder (recording.rrd, PNG figures, metrics.json)")
    demo.add_argument("--smoke", action="store_true", help="shrink sizes for a quick check")
    demo.add_argument("--quiet", action="store_true", help="no progress display")
    demo.add_argument("--json", action="store_true", help="also print the metrics as JSON")
    demo.set_defaults(run=_demo)

    table = sub.add_parser("table1", help="the paper's comparison table, all four scenarios")
    table.add_argument("--json", action="store_true", help="print rows as JSON")
    table.add_argument("--shapes", nargs="+", default=["Sshape"], help="LASA shapes, or 'all' (default Sshape)")
    table.add_argument("--methods", nargs="+", default=None, help="subset of methods (default all)")
    table.add_argument("--repeats", type=int, default=5, help="timed adaptations per row (median)")
    table.add_argument("--seed", type=int, default=0)
    table.add_argument("--threads", type=int, default=1, help="torch threads during the run (default 1)")
    table.add_argument("--strict", action="store_true", help="exit 1 if ours misses a target")
    table.set_defaults(run=_table1)

    bench = sub.add_parser("bench", help="the speed benchmark")
    bench.add_argument("--json", action="store_true", help="print the result as JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions and smaller sizes")
    bench.add_argument("--only", default=None, help="comma-separated sections: fit,adapt,batched,scaling,ik,online,obstacles")
    bench.set_defaults(run=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.run(args))
    except KeyboardInterrupt:
        print("torchpwlfd: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # one clear line for the user; -v shows the traceback
        if args.verbose:
            logging.exception("torchpwlfd %s failed", args.command)
        print(f"torchpwlfd {args.command}: error: {type(error).__name__}: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
