"""A ``pwl_identifier_node`` whose fits are artificially slow (run as a script).

``python test/slow_fit_identifier.py DELAY_S --ros-args ...``: every window's fit first sleeps
``DELAY_S`` in the fitting thread; the receive path is untouched.
"""
import sys
import time

from pwl_identifier.ros import identifier_node

from pwl_identifier.stream import windows

DELAY = float(sys.argv.pop(1))
_original = windows.WindowedIdentifier.fit


def _slow_fit(self, pw):
    time.sleep(DELAY)
    return _original(self, pw)


windows.WindowedIdentifier.fit = _slow_fit

if __name__ == '__main__':
    sys.exit(identifier_node.main())
