"""``pwl_bag``: record, play, inspect and recover rosbag2 MCAP bags.

Subcommands::

    pwl_bag record OUT.mcap [TOPIC ...] [--chunk-size B] [--compression C] [--flush-period S]
                            [--storage-layout {file,dir}] [--max-bag-size B] [--max-bag-duration S]
    pwl_bag play BAG [--rate R | --fast] [--loop] [--topics T ...] [--clock [HZ]]
    pwl_bag info BAG [--json]

BAG is an ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` + ``*.mcap``, split files
read in order as one recording).
    pwl_bag recover IN.mcap OUT.mcap

``record`` and ``play`` are ROS 2 nodes: anything after ``--ros-args`` goes to ROS (remappings,
``-r __ns:=/rig1``, ``-p use_sim_time:=true``...). On bad input every subcommand prints one line
naming the problem and exits with status 2.
"""
from __future__ import annotations

import argparse
import json
import sys

from pwl_identifier.errors import ArgumentParser, run_cli

__all__ = ['main', 'build_parser']

COMMANDS = ('record', 'play', 'info', 'recover')


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog='pwl_bag', description='Record, play, inspect and recover rosbag2 '
                       'MCAP bags (they play with `ros2 bag play` and open in Foxglove).')
    sub = p.add_subparsers(dest='command', metavar='COMMAND', parser_class=ArgumentParser)
    sub.required = True
    for add in (_add_record, _add_play, _add_info, _add_recover):
        add(sub)
    return p


def _add_record(sub) -> None:
    from pwl_identifier.ros.record import DEFAULT_TOPICS

    r = sub.add_parser('record', help='record topics into a bag (a ROS 2 node)',
                       description='Record topics, raw, into OUT.mcap until SIGINT/SIGTERM. '
                       'Each topic is subscribed when a publisher appears, with matching QoS.')
    r.add_argument('output', metavar='OUT.mcap', help='the bag to write (overwritten); with '
                   '--storage-layout dir the directory to create')
    r.add_argument('topics', nargs='*', metavar='TOPIC',
                   help='topics to record (relative names resolve in the node namespace); '
                   'default: ' + ' '.join(DEFAULT_TOPICS))
    r.add_argument('--chunk-size', type=int, default=None, metavar='BYTES',
                   help='uncompressed bytes per chunk (default 1 MiB)')
    r.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default=None,
                   help='chunk compression (default zstd)')
    r.add_argument('--flush-period', type=float, default=None, metavar='S',
                   help='seconds between writing the chunk in progress to disk (default 1); '
                   'a hard kill loses at most that much')
    r.add_argument('--storage-layout', choices=('file', 'dir'), default=None,
                   help='file: one .mcap file (default); dir: a rosbag2 directory (metadata.yaml '
                   '+ OUT_0.mcap ...), as `ros2 bag record` makes')
    r.add_argument('--max-bag-size', type=int, default=None, metavar='BYTES',
                   help='with --storage-layout dir: split when a file reaches this size')
    r.add_argument('--max-bag-duration', type=float, default=None, metavar='S',
                   help='with --storage-layout dir: split after this many seconds per file')


def _add_play(sub) -> None:
    pl = sub.add_parser('play', help='publish a bag with its recorded timing (a ROS 2 node)',
                        description='Publish the recorded bytes of BAG with the recorded '
                        'timing, scaled by --rate, or as fast as subscribers take them (--fast).')
    pl.add_argument('bag', metavar='BAG', help='an .mcap file or a rosbag2 directory')
    g = pl.add_mutually_exclusive_group()
    g.add_argument('--rate', type=float, default=None, metavar='R',
                   help='speed factor (default 1: as recorded)')
    g.add_argument('--fast', action='store_true',
                   help='wait for subscribers, then publish as fast as the readers take the '
                   "messages (flow control from an identifier's input_progress, else "
                   'acknowledgements; reliable, what was not delivered is counted)')
    pl.add_argument('--loop', action='store_true', help='replay until stopped')
    pl.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                    help='play only these topics (recorded or relative names)')
    pl.add_argument('--wait-for', nargs='+', default=None, metavar='TOPIC',
                    help='topics that need a subscriber before playing starts (default: '
                    'none; with --fast the sample topics in the bag)')
    pl.add_argument('--wait-timeout', type=float, default=None, metavar='S',
                    help='seconds to wait for those subscribers (default 30)')
    pl.add_argument('--burst', type=int, default=None, metavar='N',
                    help='with --fast: messages between waits for acknowledgement (default 100)')
    pl.add_argument('--clock', type=float, nargs='?', const=40.0, default=None, metavar='HZ',
                    help='also publish /clock with the playback time, at HZ (default 40)')
    pl.add_argument('--max-rate', type=float, default=None, metavar='MSG_PER_S',
                    help='with --fast: most messages per second, all topics (default 2000)')
    pl.add_argument('--depth', type=int, default=None, metavar='N',
                    help='keep-last depth (writer history) of every publisher, messages '
                         '(default 1000)')


def _add_info(sub) -> None:
    i = sub.add_parser('info', help='topics, types, counts, duration, sample rate, DOF names',
                       description='Summarise a bag.')
    i.add_argument('bag', metavar='BAG', help='an .mcap file or a rosbag2 directory')
    i.add_argument('--json', action='store_true', help='print JSON instead of text')


def _add_recover(sub) -> None:
    rc = sub.add_parser('recover', help='salvage an unfinished (hard-killed) recording',
                        description='Copy every complete chunk of IN (possibly truncated) into '
                        'a new, complete bag OUT.')
    rc.add_argument('input', metavar='IN.mcap', help='an .mcap file or a rosbag2 directory')
    rc.add_argument('output', metavar='OUT.mcap', help='the bag to write (a new directory for '
                    'a directory input)')


def main(argv=None) -> int:
    """Console script ``pwl_bag`` (exit 2: bad input, 1: internal error; see `errors`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    stop = None
    if argv[:1] == ['record']:     # before the slow imports: a signal now is a clean stop
        from pwl_identifier.ros.stop import StopRequest
        stop = StopRequest().install()
    from pwl_identifier.io.bag.format import BagError
    prog = f'pwl_bag {argv[0]}' if argv[:1] and argv[0] in COMMANDS else 'pwl_bag'
    try:
        return run_cli(prog, lambda a: _main(a, stop), argv, input_errors=(BagError,))
    finally:
        if stop is not None:
            stop.restore()


def _main(argv: list, stop) -> int:
    ros_args: list[str] = []
    if '--ros-args' in argv:
        k = argv.index('--ros-args')
        argv, ros_args = argv[:k], argv[k:]
    args = build_parser().parse_args(argv)
    return _RUN[args.command](args, ros_args, stop)


def _check(problems) -> None:
    """Raise `BagError` with the message of the first ``(bad, message)`` pair that is bad."""
    from pwl_identifier.io.bag.format import BagError
    for bad, message in problems:
        if bad:
            raise BagError(message)


def _info(args, ros_args, stop) -> int:
    from pwl_identifier.io.bag.info import bag_info, format_info
    info = bag_info(args.bag)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _recover(args, ros_args, stop) -> int:
    from pwl_identifier.io.bag.recover import recover
    rep = recover(args.input, args.output)
    print(rep.summary())
    for problem in rep.problems:
        print(f'  skipped: {problem}')
    return 0


def _record(args, ros_args, stop) -> int:
    from pwl_identifier.ros.record import main as record_main
    _check([
        (args.flush_period is not None and not args.flush_period > 0,
         '--flush-period must be > 0'),
        (args.chunk_size is not None and args.chunk_size < 1024, '--chunk-size must be >= 1024'),
        ((args.max_bag_size or args.max_bag_duration) and args.storage_layout != 'dir',
         '--max-bag-size/--max-bag-duration need --storage-layout dir'),
        ((args.max_bag_size or 0) < 0 or (args.max_bag_duration or 0) < 0,
         '--max-bag-size and --max-bag-duration must be >= 0'),
    ])
    return record_main(['pwl_bag'] + ros_args, output=args.output, topics=args.topics,
                       chunk_size=args.chunk_size, compression=args.compression,
                       flush_period=args.flush_period, stop=stop,
                       storage_layout=args.storage_layout,
                       max_bag_size=args.max_bag_size,
                       max_bag_duration=args.max_bag_duration)


def _play(args, ros_args, stop) -> int:
    from pwl_identifier.ros.play import main as play_main
    _check([
        (args.rate is not None and not args.rate > 0, '--rate must be > 0'),
        (args.burst is not None and args.burst < 1, '--burst must be >= 1'),
        (args.max_rate is not None and not args.max_rate >= 1, '--max-rate must be >= 1'),
        (args.clock is not None and not 0 < args.clock <= 1e4,
         '--clock must be in (0, 10000] Hz'),
        (args.depth is not None and not 1 <= args.depth <= 1_000_000,
         '--depth must be in 1..1000000'),
    ])
    return play_main(['pwl_bag'] + ros_args, bag=args.bag, rate=args.rate,
                     fast=args.fast or None, loop=args.loop or None, topics=args.topics,
                     wait_for=args.wait_for, wait_timeout=args.wait_timeout,
                     burst=args.burst, max_rate=args.max_rate, clock=args.clock,
                     depth=args.depth)


#: subcommand -> its body ``(args, ros_args, stop) -> exit status``
_RUN = {'record': _record, 'play': _play, 'info': _info, 'recover': _recover}


if __name__ == '__main__':
    sys.exit(main())
