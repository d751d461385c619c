"""The ``torchpwlfd`` console script: ``demo``, ``table1``, ``bench``.

Output for people goes to stdout (tables, JSON); progress and diagnostics go to stderr. Any
failure prints one clear line and exits non-zero.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
import textwrap
import time
from pathlib import Path
from typing import Sequence

from torchpwlfd._version import __version__

#: What ``torchpwlfd --help`` says (plain text: argparse shows it as written, so no RST markup).
DESCRIPTION = (
    "torchpwlfd: learn movement primitives from demonstrations with exact Gaussian processes and "
    "adapt them zero-shot to new via-points by pathwise (Matheron) conditioning."
)


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` after an option's help, except where there is nothing to show.

    argparse's own formatter also writes ``(default: False)`` after every flag and
    ``(default: None)`` after options whose absence means "all"; those say nothing. A help text
    that states its default itself is left as written.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or "(default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)

    def _split_lines(self, text: str, width: int) -> list[str]:
        # argparse breaks lines inside hyphenated names ("tp-" / "promp"); method names stay whole
        return textwrap.wrap(re.sub(r"\s+", " ", text).strip(), width, break_on_hyphens=False)


def _demo(args: argparse.Namespace) -> int:
    from torchpwlfd.apps.demo import run_demo

    if args.robot == "adam" and args.urdf is None:
        raise ValueError(
            "--urdf PATH is required for --robot adam: ADAM's model robotDummy.urdf (from the "
            "pathwise-conditioning paper's authors) cannot ship with torchpwlfd, it has no stated licence; "
            "pass the path of your copy of robotDummy.urdf (its meshes are not needed)")
    begin = time.perf_counter()
    metrics = run_demo(Path(args.out), smoke=args.smoke, progress=not args.quiet, robot=args.robot,
                       urdf_path=args.urdf)
    elapsed = time.perf_counter() - begin
    out = Path(args.out)
    if not args.quiet:  # --quiet: nothing at all on success (the files and the exit status say it)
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
    """The console script's parser: ``torchpwlfd [-v] {demo,table1,bench} ...`` (and ``--version``)."""
    # the method names come from the benchmark itself (16 ms on top of the package's torch import)
    from torchpwlfd.benchmarks.table1 import METHODS
    from torchpwlfd.apps.demo import ROBOTS

    parser = argparse.ArgumentParser(prog="torchpwlfd", description=DESCRIPTION, formatter_class=_HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and diagnostics")
    sub = parser.add_subparsers(dest="command", required=True)

    def add(name: str, help: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=help, formatter_class=_HelpFormatter)

    demo = add("demo", "the main job end to end: learn, adapt, IK, PyBullet check, Rerun, figures")
    demo.add_argument("--out", required=True, help="output folder (recording.rrd, PNG figures, metrics.json)")
    demo.add_argument("--robot", default="iiwa", choices=ROBOTS,
                      help="the arm of the robot part: iiwa, panda (base moved so the recorded iiwa poses "
                           "are in reach) or adam (ADAM's right arm, a generated demonstration; needs --urdf)")
    demo.add_argument("--urdf", default=None, metavar="PATH",
                      help="the robot's URDF; required for adam (robotDummy.urdf, not shipped: no stated "
                           "licence), default the preset's own for iiwa and panda")
    demo.add_argument("--smoke", action="store_true", help="shrink sizes for a quick check")
    demo.add_argument("--quiet", action="store_true",
                      help="print nothing on success: no progress, no closing lines, no warnings (errors "
                           "still print; -v still logs; --json still prints the metrics)")
    demo.add_argument("--json", action="store_true", help="also print the metrics as JSON")
    demo.set_defaults(run=_demo)

    table = add("table1", "the paper's comparison table, all four scenarios")
    table.add_argument("--json", action="store_true", help="print rows as JSON")
    table.add_argument("--shapes", nargs="+", default=["Sshape"], metavar="SHAPE",
                       help="LASA shapes, or 'all' for all 30 (default: Sshape)")
    table.add_argument("--methods", nargs="+", default=None, choices=METHODS, metavar="METHOD",
                       help=f"methods to run, any of: {', '.join(METHODS)} (default: all)")
    table.add_argument("--repeats", type=int, default=5, help="timed adaptations per row (the median is reported)")
    table.add_argument("--seed", type=int, default=0,
                       help="seeds every random choice (synthetic demonstrations, kernel selection): "
                            "the metrics are identical for a fixed seed, only the times vary")
    table.add_argument("--threads", type=int, default=1, help="torch threads during the run")
    table.add_argument("--strict", action="store_true", help="exit 1 if ours misses a target")
    table.set_defaults(run=_table1)

    bench = add("bench", "the speed benchmark")
    bench.add_argument("--json", action="store_true", help="print the result as JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions and smaller sizes")
    bench.add_argument("--only", default=None, help="comma-separated sections out of fit,adapt,batched,scaling,ik,online,"
                       "obstacles,threads (default: fit,adapt,batched,scaling)")
    bench.set_defaults(run=_bench)
    return parser


def _log_level(args: argparse.Namespace) -> int:
    """INFO with ``-v``; ERROR with ``demo --quiet`` (a warning, such as the meshes a URDF names but
    PyBullet cannot find, would break the silence; metrics.json lists the links left without
    collision geometry); WARNING otherwise."""
    if args.verbose:
        return logging.INFO
    return logging.ERROR if getattr(args, "quiet", False) else logging.WARNING


def main(argv: Sequence[str] | None = None) -> int:
    """Run the console script: ``torchpwlfd demo --out DIR [--robot iiwa|panda|adam]``, ``table1 ...``, ``bench ...``.

    Args:
        argv: the arguments after the program name (default: ``sys.argv[1:]``).

    Returns:
        The exit status: 0 on success, 1 when the command failed (one line on stderr; ``-v`` adds
        the traceback) or ``table1 --strict`` missed a target, 130 on Ctrl-C. ``--help``,
        ``--version`` and bad arguments exit through ``SystemExit`` (status 0 / 0 / 2) as argparse does.
    """
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=_log_level(args), stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "quiet", False) and not args.verbose:
        logging.captureWarnings(True)  # a library's warnings.warn goes through logging, under ERROR: not shown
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
