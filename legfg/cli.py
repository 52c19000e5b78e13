"""The ``legfg`` command line.

``legfg bench SUITE [--runs N --seed S --out DIR --executor local|dask ...]`` runs a suite;
``legfg table DIR`` and ``legfg plot DIR`` regenerate its tables and figures from the
result store in ``DIR`` without recomputing anything."""

from __future__ import annotations

import argparse
import math
import sys

from legfg.errors import LegfgError


def build_parser() -> argparse.ArgumentParser:
    from legfg.bench import SUITES

    p = argparse.ArgumentParser(prog="legfg", description=__doc__)
    sub = p.add_subparsers(dest="command_name", required=True)
    b = sub.add_parser("bench", help="run a benchmark suite")
    b.add_argument("suite", help=f"one of {', '.join(sorted(SUITES))}")
    b.add_argument("--runs", type=int, default=200, help="runs (scenarios) per cell")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", default=None, help="output directory (default bench-out/SUITE)")
    b.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: all cores; with --scheduler: the cluster's)")
    b.add_argument("--executor", default="local",
                   help="local (process pool, default) or dask (a LocalCluster of --workers "
                        "processes, or the cluster at --scheduler)")
    b.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="address of a running Dask scheduler (with --executor dask)")
    b.add_argument("--chunk", type=int, default=1100,
                   help="runs per task (larger: less per-step overhead, more memory)")
    b.add_argument("--pairs", default=None, help="e.g. AAM-ESMt,CAM-RSM (default: all eight)")
    b.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    b.add_argument("--no-anchor", action="store_true", help="skip the filterpy speed anchor")
    b.add_argument("--anchor-runs", type=int, default=4,
                   help="runs timed for filterpy and the single-run EKF in the speed anchor")
    b.add_argument("--anchor-batch", type=int, default=None,
                   help="runs timed for the batched EKF in the speed anchor "
                        "(default: --chunk, the sweep's task size)")
    b.add_argument("--scenario", action="append", metavar="FIELD=VALUE",
                   help="fix a scenario field (n_steps=5, event_timing=sample) or set its "
                        "drawn range (freq_hz=50:100); a tuple of tuples as "
                        "patches=0.15:0.35:0.05,0.6:0.8:0.05; repeatable")
    b.add_argument("--estimators", default="ekf",
                   help="slip-table1: ekf, fls (fixed-lag smoother with model-error "
                        "variables: rows fls-online, fls-smoothed), fls-white (the smoother "
                        "with white process noise only), fls-affine (model-error variables "
                        "affine in rho and rho_dot, scaled by the step's error order), "
                        "fls-trend (model-error variables a straight line in time over "
                        "each stance half), comma-separated")
    b.add_argument("--lag-strides", type=float, default=1.0,
                   help="slip-table1: smoother lag in strides")
    b.add_argument("--lags", default=None,
                   help="slip-lag: lags in strides, comma-separated (default 0.25,0.5,1,2)")
    b.add_argument("--q-scale", type=float, default=1.0,
                   help="slip-table1: multiply the calibrated process noise (sensitivity)")
    b.add_argument("--initial-errors", default="paper",
                   help="slip-table1: paper (seed 000: theta, theta_dot, rho start at the "
                        "truth) or prior (the consistency protocol: those errors drawn from "
                        "the prior the estimators are given)")
    b.add_argument("--bandwidth", default="segment",
                   help="slip-table1: lags of the smoothers' model-error white remainder "
                        "(segment: the whole half stance, the default; nw94: Newey-West's "
                        "rule of thumb; or an integer)")
    b.add_argument("--nees", action="store_true",
                   help="slip-table1: also the EKF's NEES (always on with fls; off by default "
                        "because it slows the sweep's hot path)")
    b.add_argument("--repeat", type=int, default=3,
                   help="sweep-scaling: timed trials per executor and worker count, "
                        "interleaved (the median is reported)")
    b.add_argument("--slip-model", action="append", metavar="FIELD=VALUE",
                   help="wheeled-slip: set a field of the slip-mode smoother's SlipModeModel "
                        "(e.g. q_v=0.01; fields q_v, slip_v, slip_omega, defaults 0.005, "
                        "0.5, 0.3); legged-slip: of the slip-mode smoothers' slipping "
                        "component, SlipModes (slip_sigma=0.1, slip_velocity_sigma=0.5, "
                        "crossover_speed: the modes' crossover in m/s, default the labels' "
                        "slip speed)")
    b.add_argument("--no-long", action="store_true",
                   help="wheeled-slip: skip the 10-minute timing run of the smoother")
    b.add_argument("--no-staircase", action="store_true",
                   help="quadruped-odometry: skip GTSAM's recorded staircase")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.add_argument("--command", default=None, help=argparse.SUPPRESS)
    for name, what in (("table", "markdown tables and summaries"), ("plot", "figures")):
        r = sub.add_parser(name, help=f"regenerate a finished sweep's {what} from its store")
        r.add_argument("dir", help="the sweep's --out directory")
    return p


#: the suites that read ``--estimators``; the others run their own fixed set
ESTIMATOR_SUITES = ("slip-table1", "sweep-scaling", "quadruped-odometry", "legged-slip")

#: options only some suites read (option dest -> those suites): given elsewhere with a
#: value other than its default, an option is refused rather than silently ignored
SUITE_OPTIONS = {
    "chunk": ("slip-table1", "sweep-scaling"),
    "pairs": ("slip-table1", "slip-lag", "sweep-scaling"),
    "no_cache": ("slip-table1", "slip-lag", "faults"),
    "no_anchor": ("slip-table1", "slip-lag"),
    "anchor_runs": ("slip-table1",),
    "anchor_batch": ("slip-table1",),
    "lag_strides": ("slip-table1", "sweep-scaling"),
    "q_scale": ("slip-table1", "sweep-scaling"),
    "initial_errors": ("slip-table1", "sweep-scaling"),
    "bandwidth": ("slip-table1", "sweep-scaling"),
    "nees": ("slip-table1", "sweep-scaling"),
    "lags": ("slip-lag",),
    "repeat": ("sweep-scaling",),
    "slip_model": ("wheeled-slip", "legged-slip"),
    "no_long": ("wheeled-slip",),
    "no_staircase": ("quadruped-odometry",),
}

#: options every suite reads but these (sweep-scaling times its own executors and worker
#: counts; --quiet, which only hides a progress bar, it takes and has nothing to hide)
UNREAD_BY = {"workers": ("sweep-scaling",), "scheduler": ("sweep-scaling",)}

#: numeric options and what they must be (dest -> (test, message)); None passes
_NUMBERS = {
    "runs": (lambda v: v >= 1, "must be >= 1"),
    "seed": (lambda v: v >= 0, "must be >= 0 (numpy's seeds are non-negative)"),
    "workers": (lambda v: v >= 1, "must be >= 1"),
    "chunk": (lambda v: v >= 1, "must be >= 1"),
    "anchor_runs": (lambda v: v >= 1, "must be >= 1"),
    "anchor_batch": (lambda v: v >= 1, "must be >= 1"),
    "repeat": (lambda v: v >= 1, "must be >= 1"),
    "lag_strides": (lambda v: math.isfinite(v) and v > 0, "must be a number of strides > 0"),
    "q_scale": (lambda v: math.isfinite(v) and v > 0, "must be a finite number > 0"),
}


def check_options(args, parser: argparse.ArgumentParser) -> None:
    """Refuse, with a typed error naming the option, a numeric option out of its range and
    an option the suite does not read (:data:`SUITE_OPTIONS`, and ``--estimators``)."""
    from legfg.errors import InvalidParameterError

    defaults = parser.parse_args(["bench", args.suite])
    for dest, (ok, msg) in _NUMBERS.items():
        v = getattr(args, dest, None)
        if v is not None and not ok(v):
            raise InvalidParameterError(f"--{dest.replace('_', '-')} {msg}, got {v!r}",
                                        field=dest)
    if args.estimators != "ekf" and args.suite not in ESTIMATOR_SUITES:
        raise InvalidParameterError(
            f"suite {args.suite!r} runs its own set of estimators; drop --estimators "
            f"(it is read by {', '.join(ESTIMATOR_SUITES)})", field="estimators")
    for dest in {**SUITE_OPTIONS, **UNREAD_BY}:
        readers = SUITE_OPTIONS.get(dest)
        read = args.suite in readers if readers else args.suite not in UNREAD_BY[dest]
        if getattr(args, dest) != getattr(defaults, dest) and not read:
            where = (f"it is read by {', '.join(readers)}" if readers
                     else f"every suite but {', '.join(UNREAD_BY[dest])} reads it")
            raise InvalidParameterError(
                f"suite {args.suite!r} does not read --{dest.replace('_', '-')} ({where})",
                field=dest)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from legfg.bench import get_report, get_suite

    try:
        if args.command_name in ("table", "plot"):
            return get_report(args.dir, tables=args.command_name == "table",
                              plots=args.command_name == "plot")
        check_options(args, parser)
        if args.command is None:
            args.command = "legfg " + " ".join(sys.argv[1:] if argv is None else argv)
        return get_suite(args.suite)(args)
    except LegfgError as e:
        print(f"legfg: {type(e).__name__}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
