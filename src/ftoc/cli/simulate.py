"""``ftoc simulate`` and ``ftoc show``: one run, and a saved run's metrics."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from ftoc._format import terminal_safe
from ftoc.cli.common import (
    EXIT_MEANINGLESS,
    EXIT_OK,
    EXIT_SIMULATION,
    EXIT_USAGE,
    Failure,
    compile_notice,
    format_metrics,
    positive,
)


def _controller_type(text: str) -> str:
    """``--controller``'s value: a type of the registry (``ftoc.controllers.CONTROLLERS``,
    imported only when the option is given: ``ftoc --help`` does not load numba)."""
    import argparse

    from ftoc.controllers import CONTROLLERS

    typ = text.lower()
    if typ not in CONTROLLERS:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r}: choose from "
                                         f"{', '.join(CONTROLLERS)}")
    return typ


def register(sub) -> None:
    """Add the ``simulate`` and ``show`` commands to the subparsers ``sub``."""
    s = sub.add_parser("simulate", help="run a scenario (a file or a shipped name) and save its "
                       "result",
                       description="Run a scenario (.toml, .json, a run's metrics.json or a "
                       "run folder), save signals.npz and metrics.json to --out and print "
                       "the metrics.")
    s.add_argument("scenario", metavar="SCENARIO", help="a scenario file (.toml or .json), a "
                   "run folder, or the name of a shipped scenario (see `ftoc scenarios`)")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change one value of the scenario, as if the file were edited: a "
                   "dotted key of docs/scenarios.md and a JSON value, e.g. "
                   "controller.observer.gamma=800 or controller.type=fbcst; repeatable")
    s.add_argument("--controller", type=_controller_type, metavar="TYPE",
                   help="replace the scenario's controller by one of the registered types "
                   "(bc, fbcst, proposed, ppc; another law gets the paper's parameters; "
                   "FBCST <-> proposed keep the shared gains)")
    s.add_argument("--duration", type=positive, metavar="S", help="simulated time in s")
    s.add_argument("--timing", choices=("continuous", "sampled"),
                   help="continuous-time controller or zero-order hold")
    s.add_argument("--sample-period", type=positive, metavar="S",
                   help="controller period in s (implies --timing sampled)")
    s.add_argument("--plot", action="store_true", help="also write DIR/plot.png")
    s.set_defaults(func=_cmd_simulate)

    sh = sub.add_parser("show", help="print the metrics of a saved run",
                        description="Print the metrics table of a saved run.")
    sh.add_argument("metrics", metavar="METRICS.json", help="a run's metrics.json or its folder")
    sh.add_argument("--scenario", action="store_true",
                    help="print the run's scenario as TOML instead (loadable by simulate)")
    sh.set_defaults(func=_cmd_show)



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
    from ftoc.errors import ScenarioError

    try:  # the rule of sim.timing and sim.sample_period: ftoc.config.SimConfig.retimed
        sim = sim.retimed(args.timing, args.sample_period,
                          names=("--timing", "--sample-period"))
    except ScenarioError as err:
        raise Failure(err.detail, EXIT_USAGE) from None
    return sc.with_(sim=sim), notes


def _shares_gains(old, new) -> bool:
    from ftoc.controllers import FBCST

    return isinstance(old, FBCST) and isinstance(new, FBCST)


def _preflight(sc, args):
    """The checks made before any computation: the scenario after the overrides, the
    output folder, the memory of the logged signals, the plot's dependency.

    Returns the output folder (absolute). Errors name the file (or option) and the key.
    """
    from ftoc.errors import ScenarioError
    from ftoc.result import check_output
    from ftoc.scenario import check_scenario

    try:
        check_scenario(sc)
        sc.sim.check_memory(sc.robot.n)
    except ScenarioError as err:
        opt = {"sim.duration": args.duration, "sim.sample_period": args.sample_period}
        if err.key == "sim.rms_window" and args.duration is not None:
            raise ScenarioError(_window_after_duration(sc, args.duration),
                                key=err.key) from None
        if opt.get(err.key) is not None:  # the value came from the command line
            flag = "--duration" if err.key == "sim.duration" else "--sample-period"
            raise ScenarioError(f"{flag}: {err.detail}", key=err.key) from None
        if err.key == "sim.log_every" and args.duration is not None:
            err = ScenarioError(f"{err.detail} (sim.duration = {args.duration:g} s from "
                                f"--duration)", key=err.key)
        raise err.with_file(args.scenario) from None
    out = check_output(args.out)
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise Failure("--plot needs matplotlib (pip install matplotlib)") from None
    return out


def _window_after_duration(sc, duration: float) -> str:
    """What is wrong when ``--duration`` ends the run before its RMS window starts."""
    from ftoc.config import SimConfig

    t0 = sc.sim.rms_window[0]
    default = " (the default)" if t0 == SimConfig().rms_window[0] else ""
    return (f"--duration {duration:g} s ends the run before its RMS window starts: "
            f"sim.rms_window starts at {t0:g} s{default}, and the RMS tracking error is "
            f"taken from there; give a --duration longer than {t0:g} s, or start the window "
            f"earlier with --set 'sim.rms_window=[0.0]'")


def _cmd_simulate(args) -> int:
    from ftoc.overrides import load_with_sets
    from ftoc.run import simulate

    sc = load_with_sets(args.scenario, args.set)
    sc, notes = _apply_overrides(sc, args)
    _preflight(sc, args)
    for note in notes:
        print(note, file=sys.stderr)
    out = Path(args.out)
    try:
        with compile_notice():
            res = simulate(sc, raise_on_failure=False)
    except ValueError as err:  # an engine's own check of its input: name the file and key
        from ftoc.errors import ScenarioError

        if isinstance(err, ScenarioError):
            raise err.with_file(args.scenario) from err
        msg = " ".join(str(err).split())
        raise ScenarioError(msg, key="scenario", file=args.scenario) from err
    extra = (lambda d: res.plot(d / "plot.png")) if args.plot else None
    res.save(out, extra=extra)
    print(terminal_safe(format_metrics(res.metrics, res.scenario)))
    if not res.ok:
        raise Failure(f"{res.failure_message()} (partial result saved to {out})",
                      EXIT_SIMULATION)
    print(f"saved to {out}")
    if res.metrics.get("meaningless"):
        raise Failure(f"the run is meaningless: {'; '.join(res.metrics['meaningless_reasons'])}"
                      f" (result saved to {out})", EXIT_MEANINGLESS)
    return EXIT_OK


# --- show ----------------------------------------------------------------------------------
def _cmd_show(args) -> int:
    from ftoc.errors import ResultError
    from ftoc.result import inspect_run

    p = Path(args.metrics)
    if not p.exists():
        raise Failure(f"{p}: no such run folder or metrics.json (ftoc simulate --out DIR "
                      f"writes one)")
    if p.is_dir() and not (p / "metrics.json").is_file():
        raise Failure(f"{p}: not a run folder (missing metrics.json; ftoc simulate writes "
                      f"it)")
    doc, _, mfile = inspect_run(p)
    if args.scenario:
        from ftoc.scenario import scenario_to_toml

        if not isinstance(doc.get("scenario"), dict):
            raise ResultError("no 'scenario' entry", key="scenario", file=mfile)
        try:
            text = scenario_to_toml(doc["scenario"])
        except (ValueError, TypeError, RecursionError, AttributeError) as err:
            raise ResultError(f"the scenario cannot be written as TOML: {err}",
                              key="scenario", file=mfile) from None
        print(text, end="")
        return EXIT_OK
    print(terminal_safe(format_metrics(doc["metrics"], doc.get("scenario"))))
    return EXIT_OK
