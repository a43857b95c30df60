"""``ftoc scenarios``: the scenarios, studies and tuning files shipped with ftoc, runnable by
name from any folder."""

from __future__ import annotations

import textwrap

from ftoc.cli.common import EXIT_OK, Failure


def register(sub) -> None:
    """Add the ``scenarios`` command to the subparsers ``sub``."""
    s = sub.add_parser("scenarios", help="list the scenarios, studies and tuning files shipped "
                       "with ftoc",
                       description="List the scenarios, studies and tuning files that come "
                       "with ftoc. Run one by name from any folder (ftoc simulate "
                       "paper_reproduction --out run, ftoc study run quick --out "
                       "results/quick, ftoc tune payload --out results/tune), or print one to "
                       "start your own file from (ftoc scenarios --print NAME > my.toml).")
    s.add_argument("--print", dest="show", metavar="NAME",
                   help="print the named scenario's (or study's, or tuning's) TOML file "
                   "instead of the list")
    s.add_argument("--path", action="store_true", help="also print where each file is")
    s.set_defaults(func=_cmd_scenarios)


def _cmd_scenarios(args) -> int:
    from ftoc.catalog import (
        find,
        find_study,
        find_tuning,
        shipped,
        shipped_studies,
        shipped_tunings,
    )

    if args.show is not None:
        p = find(args.show) or find_study(args.show) or find_tuning(args.show)
        if p is None:
            raise Failure(f"no shipped scenario, study or tuning named {args.show!r} "
                          f"(scenarios: {', '.join(shipped())}; studies: "
                          f"{', '.join(shipped_studies())}; tuning: "
                          f"{', '.join(shipped_tunings())})")
        print(p.read_text(encoding="utf-8"), end="")
        return EXIT_OK
    items = shipped()
    studies = shipped_studies()
    tunings = shipped_tunings()
    width = max(len(n) for n in [*items, *studies, *tunings]) + 2
    print("scenarios (ftoc simulate NAME --out DIR [--set KEY=VALUE ...]):")
    _list(items, width, args.path)
    print("\nstudies (ftoc study run NAME --out DIR; needs pip install 'ftoc[studies]'):")
    _list(studies, width, args.path, extra=False)
    print("\ntuning (ftoc tune NAME --out DIR; needs pip install 'ftoc[tuning]'):")
    _list(tunings, width, args.path, extra=False)
    print("\ncopy one: ftoc scenarios --print NAME > my.toml")
    return EXIT_OK


def _list(items, width: int, path: bool, extra: bool = True) -> None:
    for name, sc in items.items():
        needs = f" [needs: pip install 'ftoc[{sc.needs}]']" if sc.needs and extra else ""
        lines = textwrap.wrap(sc.summary + needs, width=max(40, 96 - width))
        print(f"  {name:<{width}}{lines[0] if lines else ''}")
        for line in lines[1:]:
            print("  " + " " * width + line)
        if path:
            print("  " + " " * width + str(sc.path))
