"""The ``ftoc`` command line.

::

    ftoc simulate SCENARIO.(toml|json) --out DIR [--controller bc|fbcst|proposed]
                  [--duration S] [--timing continuous|sampled] [--sample-period S] [--plot]
    ftoc show METRICS.json [--scenario]
    ftoc reproduce --out DIR [ARGS...]

Exit status: 0 on success, 1 on bad input (a ``ValueError`` from the scenario, a missing
file), 2 on a command-line usage error, 3 when a simulation stops on numerical trouble
(its partial result is still saved).  Errors are one line on stderr, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

EXIT_OK = 0
EXIT_INPUT = 1
EXIT_USAGE = 2
EXIT_SIMULATION = 3


class _Failure(Exception):
    """A one-line error with its exit status."""

    def __init__(self, message: str, code: int = EXIT_INPUT):
        super().__init__(message)
        self.code = code


# --- metrics table -------------------------------------------------------------------------
def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _fmt(x) -> str:
    v = _float(x)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v == 0:
        return "0"
    if 1e-2 <= abs(v) < 1e5:
        return f"{v:.4g}"
    return f"{v:.3e}"


def format_metrics(metrics: dict, scenario: dict | None = None) -> str:
    """A compact, per-joint table of a run's metrics (as in ``metrics.json``)."""
    rms = list(metrics.get("rms", []))
    n = len(rms)
    head = [f"controller {metrics.get('controller', '?')}",
            f"status {metrics.get('status', '?')}"]
    info = []
    if scenario is not None:
        head.insert(0, f"scenario {scenario.get('name', '?')}")
        sim = scenario.get("sim", {})
        timing = sim.get("timing", "?")
        if timing == "sampled":
            timing += f" at {_fmt(sim.get('sample_period'))} s"
        info += [f"{_fmt(sim.get('duration'))} s", timing, f"dt {_fmt(sim.get('dt'))} s"]
    if metrics.get("mass_model"):
        info.append(f"true mass model {metrics['mass_model']}")
    rows = [
        ("rms (rad)", metrics.get("rms")),
        ("rms (deg)", metrics.get("rms_deg")),
        ("max |e| (rad)", metrics.get("max_abs_error")),
        ("max |e|/bound", metrics.get("max_error_over_bound")),
        ("violation time (s)", metrics.get("violation_time")),
        ("peak |u| (N.m)", metrics.get("peak_u")),
        ("saturated fraction", metrics.get("saturation_fraction")),
    ]
    width = 12
    label_w = max(len(r[0]) for r in rows) + 2
    lines = [" | ".join(head)] + ([", ".join(info)] if info else [])
    lines += [" " * label_w + "".join(f"{'joint ' + str(i + 1):>{width}}"
                                           for i in range(n))]
    for label, vals in rows:
        if vals is None:
            continue
        lines.append(f"{label:<{label_w}}" + "".join(f"{_fmt(v):>{width}}" for v in vals))
    win = metrics.get("rms_window")
    tail = []
    if win:
        tail.append(f"rms over {_fmt(win[0])} to {_fmt(win[1])} s")
    if "guarded_evaluations" in metrics:
        tail.append(f"guarded evaluations {metrics['guarded_evaluations']} "
                    f"({100 * _float(metrics.get('guarded_fraction', 0)):.3g} %)")
    if "steps" in metrics:
        tail.append(f"{metrics['steps']} steps in {_fmt(metrics.get('wall_time_s'))} s")
    if tail:
        lines.append("; ".join(tail))
    if "failure" in metrics:
        f = metrics["failure"]
        lines.append(f"FAILED at t = {_fmt(f.get('time'))} s (step {f.get('step')}): "
                     f"{metrics.get('status')}")
    return "\n".join(lines)


# --- simulate ------------------------------------------------------------------------------
def _apply_overrides(sc, args):
    """The scenario with the command line's --controller/--duration/--timing applied."""
    from ftoc.controllers import Proposed
    from ftoc.scenario import controller_for

    notes = []
    if args.controller is not None:
        new = controller_for(args.controller, sc.controller, n=sc.robot.n)
        if new is not sc.controller:
            if _shares_gains(sc.controller, new):
                how = "the gains of eqs. (29)-(30) kept from the scenario"
                if isinstance(new, Proposed):
                    how += ", the paper's observer"
            else:
                how = "the paper's parameters"
            notes.append(f"controller switched to {new.name}: {how}")
        sc = sc.with_(controller=new)
    sim = sc.sim
    if args.duration is not None:
        t0, t1 = sim.rms_window
        if t1 is not None and t1 > args.duration:
            t1 = None  # the RMS window then ends with the (shorter) run
        sim = replace(sim, duration=args.duration, rms_window=(t0, t1))
    timing = args.timing
    if timing is None and args.sample_period is not None:
        timing = "sampled"
    if timing == "continuous":
        if args.sample_period is not None:
            raise _Failure("--sample-period is only used with --timing sampled", EXIT_USAGE)
        sim = replace(sim, timing="continuous", sample_period=None)
    elif timing == "sampled":
        period = args.sample_period if args.sample_period is not None else sim.sample_period
        if period is None:
            raise _Failure("--timing sampled needs --sample-period (the scenario has none)",
                           EXIT_USAGE)
        sim = replace(sim, timing="sampled", sample_period=period)
    return sc.with_(sim=sim), notes


def _shares_gains(old, new) -> bool:
    from ftoc.controllers import FBCST

    return isinstance(old, FBCST) and isinstance(new, FBCST)


def _cmd_simulate(args) -> int:
    from ftoc.scenario import load_scenario
    from ftoc.simulator import SimulationError, simulate

    sc = load_scenario(args.scenario)
    sc, notes = _apply_overrides(sc, args)
    for note in notes:
        print(note, file=sys.stderr)
    out = Path(args.out)
    try:
        res = simulate(sc)
    except SimulationError as err:
        if err.result is not None:
            err.result.save(out)
            print(format_metrics(err.result.metrics, err.result.scenario))
        raise _Failure(f"{err} (partial result saved to {out})", EXIT_SIMULATION) from None
    res.save(out)
    if args.plot:
        res.plot(out / "plot.png")
    print(format_metrics(res.metrics, res.scenario))
    print(f"saved to {out}")
    return EXIT_OK


# --- show ----------------------------------------------------------------------------------
def _cmd_show(args) -> int:
    p = Path(args.metrics)
    if p.is_dir():
        p = p / "metrics.json"
    doc = json.loads(p.read_text())
    if not isinstance(doc, dict) or "metrics" not in doc:
        raise _Failure(f"{p}: not a run's metrics.json (no 'metrics' entry)")
    if args.scenario:
        from ftoc.scenario import scenario_to_toml

        if "scenario" not in doc:
            raise _Failure(f"{p}: no 'scenario' entry")
        print(scenario_to_toml(doc["scenario"]), end="")
        return EXIT_OK
    print(format_metrics(doc["metrics"], doc.get("scenario")))
    return EXIT_OK


# --- sweep ---------------------------------------------------------------------------------
def _parse_set(text: str) -> tuple[str, list]:
    key, sep, values = text.partition("=")
    if not sep or not key:
        raise _Failure(f"--set takes KEY=[V1, V2, ...], got {text!r}", EXIT_USAGE)
    try:
        vals = json.loads(values)
    except json.JSONDecodeError:
        raise _Failure(f"--set {key}: the values must be a JSON list, e.g. [100, 500], got "
                       f"{values!r}", EXIT_USAGE) from None
    if not isinstance(vals, list) or not vals:
        raise _Failure(f"--set {key}: the values must be a non-empty JSON list, got {values!r}",
                       EXIT_USAGE)
    return key.strip(), vals


def _cmd_sweep(args) -> int:
    from ftoc.batch import sweep
    from ftoc.scenario import load_scenario

    sc = load_scenario(args.scenario)
    params = dict(_parse_set(t) for t in args.set)

    def progress(done, total, point):
        print(f"[{done}/{total}] " + ", ".join(f"{k}={v}" for k, v in point.items()),
              file=sys.stderr, flush=True)

    table = sweep(sc, params, workers=args.workers, progress=progress)
    table.save(args.out)
    print(table.format())
    print(f"saved to {Path(args.out) / 'sweep.csv'} and sweep.json")
    return EXIT_OK


# --- reproduce -----------------------------------------------------------------------------
def _cmd_reproduce(args) -> int:
    try:
        mod = importlib.import_module("ftoc.reproduce")  # lazily: it is the heavy part
    except ModuleNotFoundError as err:
        if err.name != "ftoc.reproduce":  # a dependency of the module is missing
            raise _Failure(f"ftoc reproduce needs the module {err.name!r}: {err}") from None
        raise _Failure("ftoc reproduce is not available: the module ftoc.reproduce is "
                       "missing") from None
    kwargs = {}
    if args.args:
        if "argv" not in inspect.signature(mod.main).parameters:
            raise _Failure(f"ftoc reproduce takes no extra arguments, got {args.args}",
                           EXIT_USAGE)
        kwargs["argv"] = list(args.args)
    rv = mod.main(Path(args.out), **kwargs)
    return int(rv) if isinstance(rv, int) else EXIT_OK


# --- entry point ---------------------------------------------------------------------------
def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ftoc``."""
    p = argparse.ArgumentParser(
        prog="ftoc", description="Finite-time output control of manipulators with "
        "time-varying output constraints (Tran et al., IEEE Access 2022).",
        epilog="exit status: 0 ok, 1 bad input, 2 usage error, 3 simulation stopped on "
        "numerical trouble. Scenario keys: docs/scenarios.md.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="run a scenario file and save its result",
                       description="Run a scenario (.toml, .json, a run's metrics.json or a "
                       "run folder), save signals.npz and metrics.json to --out and print "
                       "the metrics.")
    s.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml or .json)")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument("--controller", type=str.lower, choices=("bc", "fbcst", "proposed"),
                   help="replace the scenario's controller (another law gets the paper's "
                   "parameters; FBCST <-> proposed keep the shared gains)")
    s.add_argument("--duration", type=_positive, metavar="S", help="simulated time in s")
    s.add_argument("--timing", choices=("continuous", "sampled"),
                   help="continuous-time controller or zero-order hold")
    s.add_argument("--sample-period", type=_positive, metavar="S",
                   help="controller period in s (implies --timing sampled)")
    s.add_argument("--plot", action="store_true", help="also write DIR/plot.png")
    s.set_defaults(func=_cmd_simulate)

    sh = sub.add_parser("show", help="print the metrics of a saved run",
                        description="Print the metrics table of a saved run.")
    sh.add_argument("metrics", metavar="METRICS.json", help="a run's metrics.json or its folder")
    sh.add_argument("--scenario", action="store_true",
                    help="print the run's scenario as TOML instead (loadable by simulate)")
    sh.set_defaults(func=_cmd_show)

    w = sub.add_parser("sweep", help="run a scenario over a grid of parameter values",
                       description="Run SCENARIO at every combination of the --set values "
                       "(dotted keys of docs/scenarios.md, as metrics.json writes them) and "
                       "save sweep.csv and sweep.json to --out.")
    w.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml or .json)")
    w.add_argument("--set", action="append", required=True, metavar="KEY=[V1,...]",
                   help="a parameter and its values as a JSON list, e.g. "
                   "controller.observer.gamma=[100,500]; repeat for a grid")
    w.add_argument("--workers", type=int, default=1, help="processes to run points in")
    w.add_argument("--out", required=True, metavar="DIR", help="output folder")
    w.set_defaults(func=_cmd_sweep)

    r = sub.add_parser("reproduce", help="reproduce the paper's Section IV (ftoc.reproduce)",
                       description="Run ftoc.reproduce.main(DIR); any other arguments are "
                       "passed on to it as main(DIR, argv=[...]).")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder")
    r.set_defaults(func=_cmd_reproduce)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ftoc`` command line; return the exit status."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "reproduce":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.args = extra
    from ftoc.simulator import SimulationError

    try:
        return args.func(args)
    except _Failure as err:
        print(f"ftoc: error: {_one_line(err)}", file=sys.stderr)
        return err.code
    except SimulationError as err:
        print(f"ftoc: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_SIMULATION
    except (ValueError, OSError) as err:
        print(f"ftoc: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_INPUT


def _one_line(err: Exception) -> str:
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    return " ".join(str(err).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
