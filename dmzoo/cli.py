"""``dmzoo`` command line: dispatches sub-commands to the packages that own them."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dmzoo`` script; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: dmzoo {data,zoo,sweep} ...")
        return 0 if args else 2
    if args[0] == "data":
        from dmzoo.data.cli import main as data_main

        return data_main(args[1:])
    if args[0] == "zoo":
        from dmzoo.zoo.cli import zoo_main

        return zoo_main(args[1:])
    if args[0] == "sweep":
        from dmzoo.zoo.cli import sweep_main

        return sweep_main(args[1:])
    print(f"error: unknown command {args[0]!r}; expected one of: data, zoo, sweep", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
