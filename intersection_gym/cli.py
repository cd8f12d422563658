"""The ``intersection-gym`` command: ``intersection-gym demo [...]`` (more subcommands as stages land)."""

from __future__ import annotations

import sys

from intersection_gym import demo

COMMANDS = {"demo": demo.main}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        print(f"usage: intersection-gym {{{','.join(COMMANDS)}}} [options]   (each takes --help)")
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
