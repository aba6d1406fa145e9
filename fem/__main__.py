"""``python -m fem SCENE --out DIR [...]`` = ``loopgel run SCENE --solver fem --out DIR [...]``.

The same flags (``loopgel run --help``); runs under mpirun (rank 0 writes)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from loopgel_cli.main import main as cli

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--solver" in argv:
        print("python -m fem: error: --solver is implied (fem); use loopgel run for the gLSM", file=sys.stderr)
        return 2
    return cli(["run", "--solver", "fem", *argv])


if __name__ == "__main__":
    sys.exit(main())
