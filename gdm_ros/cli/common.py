"""What every console entry point shares: how a user error ends the program.

Library code raises the typed exceptions of :mod:`gdm_ros.errors`; only an entry point turns one into a single
``error: <prog>: <message>`` line on stderr and exit status :data:`USER_ERROR` (the status argparse uses for a bad
command line, so a caller sees one status for "you asked for something that cannot be done"). A traceback is kept
for what is not a :class:`~gdm_ros.errors.GdmError`: that is a bug, not a user error.
"""
from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import ParamSpec

from gdm_ros.errors import GdmError

#: exit status of a user error (bad file, bad option value), as argparse's for a bad command line
USER_ERROR = 2

_P = ParamSpec('_P')


def report_user_error(prog: str, exc: GdmError) -> int:
    """Print ``error: <prog>: <exc>`` as one line on stderr; returns :data:`USER_ERROR`."""
    print(f'error: {prog}: {exc}', file=sys.stderr)
    return USER_ERROR


def console_main(prog: str) -> Callable[[Callable[_P, int]], Callable[_P, int]]:
    """Decorate a console ``main``: a :class:`~gdm_ros.errors.GdmError` it raises becomes one line and status 2.

    Args:
        prog: the executable's name, as the user typed it (``setup.py`` console script name).

    Returns:
        A decorator; the decorated ``main`` returns its own status, or :data:`USER_ERROR` after a user error.
    """
    def decorate(main: Callable[_P, int]) -> Callable[_P, int]:
        @functools.wraps(main)
        def run(*args: _P.args, **kwargs: _P.kwargs) -> int:
            try:
                return main(*args, **kwargs)
            except GdmError as exc:
                return report_user_error(prog, exc)
        return run
    return decorate
