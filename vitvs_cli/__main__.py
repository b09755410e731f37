"""`python -m vitvs_cli` and the `vitvs` command: the command line.

The command line's modules (typer, numpy, OpenCV, torch) take a moment to import; a Ctrl-C in
that moment ends with one line ("vitvs: interrupted") and exit code 130, as cli.main's does,
not a traceback.
"""

import sys


def run() -> None:
    try:
        from .cli import main
    except KeyboardInterrupt:
        print("vitvs: interrupted", file=sys.stderr)
        sys.exit(130)
    main()


if __name__ == "__main__":
    run()
