"""A deliberately slow ``pwl_identifier_node`` for flow-control tests (run as a script).

``python test/slow_identifier.py DELAY_S --ros-args ...``: every sample callback first sleeps
``DELAY_S``; the samples each topic's callback got are counted independently of the node (from
the raw messages) and printed as ``taken {topic: samples}`` when the node stops.
"""
import atexit
import json
import sys
import time

from pwl_identifier.io import cdr

from pwl_identifier.ros import identifier_node

DELAY = float(sys.argv.pop(1))
TAKEN: dict = {}
_original = identifier_node.PwlIdentifierNode._on_samples


def _slow_on_samples(self, channel, raw):
    time.sleep(DELAY)
    block = cdr.decode_joint_trajectory(raw)
    TAKEN[channel] = TAKEN.get(channel, 0) + len(block.offsets_ns)
    _original(self, channel, raw)


@atexit.register
def _report():
    print('taken ' + json.dumps(TAKEN, sort_keys=True), flush=True)


identifier_node.PwlIdentifierNode._on_samples = _slow_on_samples

if __name__ == '__main__':
    sys.exit(identifier_node.main())
