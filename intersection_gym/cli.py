"""The ``intersection-gym`` command: ``intersection-gym <subcommand> [options]``, each subcommand a module's ``main``.

Subcommands are imported on use, so ``intersection-gym demo`` does not import torch.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "demo": "intersection_gym.demo",
    "collect": "intersection_gym.data.collect",
    "evaluate": "intersection_gym.evaluation",
    "convert-interaction": "intersection_gym.data.interaction",
    "convert-ngsim": "intersection_gym.data.ngsim",
    "reproduce": "intersection_gym.reproduce.__main__",
    "sweep": "intersection_gym.reproduce.sweep",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        print(f"usage: intersection-gym {{{','.join(COMMANDS)}}} [options]   (each takes --help)")
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    return importlib.import_module(COMMANDS[argv[0]]).main(argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
