"""The one ``main()`` of every node: help, startup errors, signals, shutdown.

``run_node`` answers ``--help`` before ``rclpy.init``, turns a bad ``--ros-args`` rule or a
`~pwl_identifier.errors.StartupError` into one line on stderr and exit status 2, and treats
SIGINT / SIGTERM as a clean stop (exit status 0) at any moment — also while the node is still
being constructed or the executor is between two waits, where rclpy reports the shut-down
context as an ``RCLError`` ("publisher's context is invalid", "failed to initialize wait set")
rather than an ``ExternalShutdownException``. Any other exception is an internal error: one
line and exit status 1 (the traceback with ``PWL_DEBUG=1``).
"""
from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from pwl_identifier.errors import (EXIT_INPUT, EXIT_OK, StartupError, debug_requested,
                                   report_internal_error)
from pwl_identifier.ros.node_help import wants_help

__all__ = ['run_node']


def run_node(name: str, make_node: Callable[[], object], args: Sequence[str] | None = None, *,
             help_text: Callable[[], str] | None = None,
             run: Callable[[object], None] | None = None,
             startup_errors: tuple = (), finished: tuple = (),
             signal_handler_options=None) -> int:
    """Run one node until it ends, a signal stops it, or it fails; return the exit status.

    Parameters
    ----------
    name : str
        The node's name, which every message starts with.
    make_node : callable
        Builds the node (after ``rclpy.init``); may raise `StartupError`.
    args : sequence of str, optional
        Command-line arguments (``sys.argv`` by default), ``--ros-args`` included.
    help_text : callable, optional
        Returns the ``--help`` text; printed (exit 0) without initialising ROS.
    run : callable, optional
        ``run(node)`` does the node's work; by default a single-threaded executor spins the
        node (built right after ``rclpy.init``: an executor built after a signal's shutdown
        prints an ignored exception from its ``__del__``).
    startup_errors : tuple of exception types
        Further errors that mean a bad configuration (one line, exit status 2).
    finished : tuple of exception types
        Errors that mean the node is done (e.g. a simulation that reached its end): exit 0.
    signal_handler_options : rclpy.signals.SignalHandlerOptions, optional
        Passed to ``rclpy.init`` (a node that handles signals itself passes ``NO``).
    """
    argv = list(sys.argv[1:] if args is None else args)
    if help_text is not None and wants_help(argv):
        print(help_text(), end='')
        return EXIT_OK
    session, code = _Session(), EXIT_OK
    init_kw = {} if signal_handler_options is None else \
        {'signal_handler_options': signal_handler_options}
    try:
        rclpy.init(args=args, **init_kw)
    except Exception as exc:  # noqa: BLE001 - rcl's argument parser: bad input, one line
        print(f'{name}: cannot start: {exc}', file=sys.stderr)
        return EXIT_INPUT
    try:
        session.run(make_node, run)
    except (StartupError, *startup_errors) as exc:
        print(f'{name}: {exc}', file=sys.stderr)
        code = EXIT_INPUT
    except (KeyboardInterrupt, ExternalShutdownException, *finished):
        pass
    except Exception as exc:  # noqa: BLE001 - a signal's shutdown, or an internal error
        if rclpy.ok():
            code = report_internal_error(name, exc, debug_requested(argv))
        # else: a signal shut the context down under the node: a clean stop
    finally:
        session.close()
    return code


class _Session:
    """The node and (with no ``run``) the executor of one run, torn down whatever happened.

    Each is set as soon as it exists, so that a signal or an error at any moment of the start
    leaves :meth:`close` what to shut down.
    """

    def __init__(self):
        self.node = None
        self.executor = None

    def run(self, make_node: Callable[[], object], run: Callable[[object], None] | None):
        """Build the node and do its work: ``run(node)``, or spin it in the executor."""
        if run is None:
            self.executor = SingleThreadedExecutor()
        self.node = make_node()
        if run is None:
            self.executor.add_node(self.node)
            self.executor.spin()
        else:
            run(self.node)

    def close(self) -> None:
        """Shut the executor down, destroy the node, shut rclpy down (if not yet)."""
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=0)
        _destroy(self.node)
        rclpy.try_shutdown()


def _destroy(node) -> None:
    if node is None:
        return
    try:
        node.destroy_node()
    except Exception:  # noqa: BLE001 - only after a shutdown; a bug here is reported below
        if rclpy.ok():
            raise
