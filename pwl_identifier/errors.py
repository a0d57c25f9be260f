"""One error convention for every executable of the package (ROS-free).

Bad input (a missing file, an invalid option or parameter, a malformed bag) is one line on
stderr and exit status 2; an internal error (a bug) is one line and exit status 1, with the
traceback only when asked for (``--debug`` on the command line, or the environment variable
``PWL_DEBUG=1``); an interrupt (Ctrl-C) is exit status 130; a closed pipe
(``pwl_bag info BAG | head``) is a normal end.
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence

__all__ = ['ArgumentParser', 'DEBUG_ENV', 'DEBUG_HELP', 'InputError', 'StartupError',
           'debug_requested', 'report_internal_error', 'run_cli']

DEBUG_ENV = 'PWL_DEBUG'
"""Environment variable: set to 1 to see the traceback of an internal error."""

DEBUG_HELP = f'print the traceback of an internal error (or set {DEBUG_ENV}=1)'

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class InputError(Exception):
    """Bad input the user can fix; the message names what is wrong (exit status 2)."""


class StartupError(InputError):
    """A node cannot start with these parameters; the message names the parameter."""


def debug_requested(argv: Sequence[str] = ()) -> bool:
    """True when ``--debug`` is among ``argv`` or ``PWL_DEBUG`` is set to a true value."""
    env = os.environ.get(DEBUG_ENV, '').strip().lower()
    return '--debug' in argv or env not in ('', '0', 'false', 'no', 'off')


class ArgumentParser(argparse.ArgumentParser):
    """argparse under the convention: a usage error is one line, ``prog: message``, exit 2;
    ``--help`` lists ``--debug`` (which `run_cli` takes out of the arguments)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if self.add_help:
            self.add_argument('--debug', action='store_true', help=DEBUG_HELP)

    def error(self, message):
        self.exit(EXIT_INPUT, f'{self.prog}: {message}\n')


def report_internal_error(prog: str, exc: BaseException, debug: bool) -> int:
    """One line naming the error (the traceback too when ``debug``); returns exit status 1."""
    if debug:
        traceback.print_exception(exc, file=sys.stderr)
    print(f'{prog}: internal error: {exc.__class__.__name__}: {exc}'
          + ('' if debug else f' (--debug or {DEBUG_ENV}=1 shows the traceback)'),
          file=sys.stderr)
    return EXIT_INTERNAL


def run_cli(prog: str, body: Callable[[list], int], argv: Sequence[str] | None = None, *,
            input_errors: tuple = ()) -> int:
    """Run a command-line tool's ``body(argv)`` under the package's error convention.

    Parameters
    ----------
    prog : str
        The name the messages start with (``pwl_identify``).
    body : callable
        Takes the argument list (``--debug`` removed) and returns the exit status.
    argv : sequence of str, optional
        The arguments; ``sys.argv[1:]`` by default.
    input_errors : tuple of exception types
        Errors that mean bad input (besides `InputError`): one line, exit status 2.

    Returns
    -------
    int
        The exit status: ``body``'s, 2 for bad input, 1 for an internal error, 130 for an
        interrupt.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(argv)
    argv = [a for a in argv if a != '--debug']
    try:
        return body(argv)
    except (InputError, *input_errors) as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_OK
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the convention: one line, traceback on request
        return report_internal_error(prog, exc, debug)


def _silence_stdout() -> None:
    """After a closed pipe: point stdout at /dev/null so the interpreter's flush is quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
