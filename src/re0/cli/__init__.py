"""The ``re0`` command line: thin wrappers that parse, call the library and print.

Errors meant for users (:class:`re0.scene.types.SceneError`) are printed as one line
and exit with status 2; anything else is a bug and shows its traceback. The commands
live in :mod:`re0.cli.segment` (running re0 on scans), :mod:`re0.cli.export` (results
for other viewers) and :mod:`re0.cli.tools` (the rest); their run options in
:mod:`re0.cli.options`.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import warnings
from typing import Any, NoReturn

from re0 import __version__
from re0.scene.types import SceneError


def _warn_one_line(
    message: Any, category: Any, filename: Any, lineno: Any, *a: Any, **k: Any
) -> None:
    print(f"re0: warning: {message}", file=sys.stderr)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as re0's one line (the usage is one ``--help`` away)."""

    def error(self, message: str) -> NoReturn:
        print(f"re0: error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    from re0.cli import export, live, segment, tools

    p = _Parser(
        prog="re0",
        description="Zero-shot 3D instance segmentation of posed RGB-D scans (RE0).",
    )
    p.add_argument("--version", action="version", version=f"re0 {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    segment.add_parsers(sub)
    live.add_parsers(sub)
    tools.add_parsers(sub)
    export.add_parsers(sub)
    return p


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a KeyboardInterrupt so that it unwinds as Ctrl-C does."""


def _terminate(signum: int, frame: Any) -> None:
    """SIGTERM as Ctrl-C: the ``finally`` blocks run (a staging folder is removed)."""
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    warnings.showwarning = _warn_one_line
    if threading.current_thread() is threading.main_thread():  # signals: main thread only
        previous = signal.signal(signal.SIGTERM, _terminate)
    else:
        previous = None
    try:
        parser = build_parser()  # plug-ins (entry points) load here: their names in --help
        args = parser.parse_args(argv)  # inside: option parsers raise SceneError too
        return int(args.func(args))
    except SceneError as err:
        print(f"re0: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        if isinstance(err, _Terminated):
            print("re0: terminated", file=sys.stderr)
            return 143  # 128 + SIGTERM, as a shell reports it
        print("re0: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
