"""Entry point of the ``auvgraph`` command.

Each sub-command lives in its own module with ``register(subparsers)``; this
module only assembles them and turns input errors into exit status 2 with one
line on stderr (no traceback), as FORMAT.md promises.
"""

from __future__ import annotations

import argparse
import sys

from auvgraph import __version__
from auvgraph.errors import AuvgraphError

SUBCOMMANDS = ("simulate", "identify", "smooth", "evaluate", "view")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(
        prog="auvgraph",
        description="Re-localise an AUV through the blue-water descent with a factor-graph smoother.",
    )
    parser.add_argument("--version", action="version", version=f"auvgraph {__version__}")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"auvgraph.cli.{name}").register(sub)
    # Commands beyond FORMAT.md's five register themselves here when present.
    for name in ("smooth_archive", "import_logs", "export", "follow", "replay"):
        try:
            module = importlib.import_module(f"auvgraph.cli.{name}")
        except ModuleNotFoundError:
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from auvgraph import progress

    progress.set_quiet(args.quiet)
    _terminate_like_interrupt()
    try:
        status = args.func(args)
    except AuvgraphError as exc:
        print(f"auvgraph {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except FileExistsError as exc:
        print(f"auvgraph {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"auvgraph {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    return EXIT_OK if status is None else int(status)


def _terminate_like_interrupt() -> None:
    """Make SIGTERM unwind like Ctrl-C, so temporary result directories are removed."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (e.g. called from a worker): leave it alone
        pass


if __name__ == "__main__":
    sys.exit(main())
