"""``ftoc codegen``: a scenario's configured controller as C99 (docs/realtime.md)."""

from __future__ import annotations

import sys

from ftoc.cli.common import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, Failure, compile_notice, positive
from ftoc.cli.simulate import _apply_overrides, _controller_type


def register(sub) -> None:
    """Add the ``codegen`` command to the subparsers ``sub``."""
    c = sub.add_parser(
        "codegen", help="write a scenario's controller as C99 for a real-time target",
        description="Write the configured controller of a scenario (reference, bounds, law, "
        "observer, saturation, delay; every constant baked in) as dependency-free C99: "
        "ftoc_controller.h/.c, an example periodic loop, a Makefile and a README, into --out. "
        "The controller is sampled: a continuous-timing scenario needs --sample-period. "
        "--check compiles the code and verifies it against ftoc's kernels.")
    c.add_argument("scenario", metavar="SCENARIO", help="a scenario file (.toml or .json), a "
                   "run folder, or the name of a shipped scenario (see `ftoc scenarios`)")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder (created; our "
                   "files in it are replaced, others left alone)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change one value of the scenario (as `ftoc simulate --set`)")
    c.add_argument("--controller", type=_controller_type, metavar="TYPE",
                   help="replace the scenario's controller (bc, fbcst, proposed, ppc)")
    c.add_argument("--timing", choices=("continuous", "sampled"),
                   help="the scenario's timing (the generated code needs 'sampled')")
    c.add_argument("--sample-period", type=positive, metavar="S",
                   help="controller period in s (implies --timing sampled)")
    c.add_argument("--duration", type=positive, metavar="S",
                   help="simulated time of the --check runs, in s (default: the scenario's)")
    c.add_argument("--precision", choices=("double", "float"), default="double",
                   help="the C type of every number (default double; float for targets "
                   "without double, its accuracy in docs/realtime.md)")
    c.add_argument("--check", action="store_true",
                   help="compile the code with the system compiler and verify it: the replay "
                   "of a sampled run sample by sample, and the closed loop on ftoc's plant "
                   "against the native run's metrics, both to 1e-9")
    c.set_defaults(func=_cmd_codegen)


def _cmd_codegen(args) -> int:
    from ftoc.codegen.build import CompilerError
    from ftoc.codegen.emit import CodegenError, generate
    from ftoc.codegen.folder import check_out, write
    from ftoc.errors import ScenarioError
    from ftoc.overrides import load_with_sets
    from ftoc.provenance import provenance
    from ftoc.scenario import check_scenario

    check_out(args.out)
    sc = load_with_sets(args.scenario, args.set)
    sc, notes = _apply_overrides(sc, args)
    for note in notes:
        print(note, file=sys.stderr)
    try:
        if sc.sim.timing != "sampled":
            raise CodegenError("sim.timing = 'continuous': the generated controller is "
                               "sampled; give its period with --sample-period S",
                               key="sim.timing")
        check_scenario(sc)
        prov = provenance()
        short = (prov.get("git_commit") or "no commit")[:12]
        gen = generate(sc, precision=args.precision,
                       provenance=f"ftoc {prov['ftoc']}, commit {short}")
    except ScenarioError as err:
        raise err.with_file(args.scenario) from None
    out = write(gen, sc, args.out, command_line=prov["command_line"], provenance=prov)
    print(f"{gen.law} on the {gen.robot} robot, {gen.n} joints, Ts = {gen.ts:g} s, delay "
          f"{gen.delay}, {gen.precision}: written to {out}")
    if not args.check:
        return EXIT_OK
    from ftoc.codegen.check import check

    csc = sc
    if args.duration is not None:
        from dataclasses import replace

        t0, t1 = sc.sim.rms_window
        if t1 is not None and t1 > args.duration:
            t1 = None
        csc = sc.with_(sim=replace(sc.sim, duration=args.duration, rms_window=(t0, t1)))
    try:
        with compile_notice():
            report = check(csc, gen, out)
    except CompilerError as err:
        raise Failure(str(err).splitlines()[0] + " (the compiler's message: run it in "
                      f"{out} with make)", EXIT_INPUT) from None
    for line in report.lines():
        print(line)
    exact = gen.precision == "double"
    summary = (f"Checked by `ftoc codegen --check` over {csc.sim.duration:g} s: the replay's "
               f"largest command error {report.replay.max_error:.3g} of |u| (or 1 N.m), the "
               f"closed loop's largest metric difference "
               f"{max(r for _, r, _ in report.metrics):.3g} (relative).")
    write(gen, sc, args.out, command_line=prov["command_line"], provenance=prov,
          verified=summary)
    if report.ok:
        print(f"check passed in {report.seconds:.1f} s: the C agrees with ftoc's kernels")
        return EXIT_OK
    if not exact:
        print("float precision is not held to 1e-9: the figures above are its accuracy "
              "against the double-precision kernels")
        return EXIT_OK
    raise Failure("the generated code disagrees with ftoc's kernels (see above): please "
                  "report it", EXIT_INTERNAL)
