"""``ftoc scenarios``: the scenarios shipped with ftoc, runnable by name from any folder."""

from __future__ import annotations

import textwrap

from ftoc.cli.common import EXIT_OK, Failure


def register(sub) -> None:
    """Add the ``scenarios`` command to the subparsers ``sub``."""
    s = sub.add_parser("scenarios", help="list the scenarios shipped with ftoc",
                       description="List the scenarios that come with ftoc. Run one by name "
                       "from any folder (ftoc simulate paper_reproduction --out run), or print "
                       "one to start your own file from (ftoc scenarios --print NAME > my.toml).")
    s.add_argument("--print", dest="show", metavar="NAME",
                   help="print the named scenario's TOML file instead of the list")
    s.add_argument("--path", action="store_true", help="also print where each file is")
    s.set_defaults(func=_cmd_scenarios)


def _cmd_scenarios(args) -> int:
    from ftoc.catalog import find, shipped

    if args.show is not None:
        p = find(args.show)
        if p is None:
            raise Failure(f"no shipped scenario named {args.show!r} (shipped: "
                          f"{', '.join(shipped())})")
        print(p.read_text(encoding="utf-8"), end="")
        return EXIT_OK
    items = shipped()
    width = max(len(n) for n in items) + 2
    for name, sc in items.items():
        summary = sc.summary + (f" [needs: pip install 'ftoc[{sc.needs}]']" if sc.needs else "")
        lines = textwrap.wrap(summary, width=max(40, 96 - width))
        print(f"{name:<{width}}{lines[0] if lines else ''}")
        for line in lines[1:]:
            print(" " * width + line)
        if args.path:
            print(" " * width + str(sc.path))
    print("\nrun one: ftoc simulate NAME --out DIR [--set KEY=VALUE ...]; "
          "copy one: ftoc scenarios --print NAME > my.toml")
    return EXIT_OK
