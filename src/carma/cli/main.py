"""carma's command line: a thin layer over the library.

Examples::

    carma run scene_009_PsortO --config trigger --out out/trigger
    carma eval tsr out/trigger scene_009_PsortO/ground_truth/False-True-False --json
    carma eval events scene_009_PsortO --run trigger-label-gpt-4o-0 --json
    carma report scene_009_PsortO
    carma view out/trigger --png timeline.png
    carma batch scene_009_PsortO --config all --reasoner replay local --out out/grid

A user's mistake (a missing file, a bad value) is one line on stderr and exit code 2;
``--debug`` keeps the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys
from collections.abc import Sequence

from carma import __version__
from carma.errors import CarmaError

logger = logging.getLogger("carma")

# Subcommand modules, each with ``add_parser(subparsers)``; imported only to build the parser.
_COMMANDS = ("carma.cli.run", "carma.cli.eval", "carma.cli.memory", "carma.cli.view", "carma.cli.batch")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        # argparse's own usage errors also exit 2, with the usage line first.
        self.print_usage(sys.stderr)
        raise SystemExit(_fail(message))


def _fail(message: str) -> int:
    from carma.untrusted import printable

    sys.stderr.write(f"carma: error: {printable(message)}\n")
    return 2


class _SafeRecords(logging.Filter):
    """Every log line as text, not control (escape sequences shown), and with anything
    shaped like a credential redacted: httpx's INFO lines print the request URL, which may
    hold ``user:password@`` or ``?api_key=``."""

    def filter(self, record: logging.LogRecord) -> bool:
        from carma.redaction import redact
        from carma.untrusted import printable

        record.msg = printable(redact(record.getMessage()))
        record.args = None
        return True


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="carma", description="Situational grounding of human-robot group interaction (CARMA).")
    parser.add_argument("--version", action="version", version=f"carma {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _COMMANDS:
        try:
            module = importlib.import_module(name)
        except ImportError as e:  # a part not installed must not break the others
            logger.debug("command module %s unavailable: %s", name, e)
            continue
        module.add_parser(sub)
    return parser


def _setup_logging(verbose: int, quiet: bool) -> None:
    from rich.console import Console
    from rich.logging import RichHandler

    level = (
        logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING)
    )
    handler = RichHandler(
        console=Console(stderr=True), show_path=False, show_time=False, markup=False, rich_tracebacks=False
    )
    handler.addFilter(_SafeRecords())
    logging.basicConfig(level=level, format="%(message)s", handlers=[handler], force=True)
    if not verbose:
        # Progress bars show the work; the per-step INFO lines only with -v.
        logging.getLogger("carma").setLevel(logging.WARNING if not quiet else logging.ERROR)


def cli(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 a failed check, 2 bad input)."""
    # MediaPipe's native logging would otherwise flood stderr around the progress bar.
    os.environ.setdefault("GLOG_minloglevel", "2")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return int(e.code) if isinstance(e.code, int) else 2
    _setup_logging(args.verbose, args.quiet)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CarmaError as e:
        if args.debug:
            raise
        return _fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    except KeyboardInterrupt:
        return _fail("interrupted")
    except BrokenPipeError:
        return 0


def _verbose(argv: Sequence[str]) -> bool:
    return any(a == "--verbose" or re.fullmatch(r"-v+", a) for a in argv)


def main() -> None:
    # Native log lines (MediaPipe) are filtered at the descriptor, so only for the command
    # itself: ``cli()`` called in-process (tests, notebooks) leaves fd 2 alone.
    if not _verbose(sys.argv[1:]):
        from carma.native_logs import filter_native_stderr

        filter_native_stderr()
    sys.exit(cli())


if __name__ == "__main__":
    main()
