"""``pwl_simulate``: write a simulation to an MCAP bag (and/or ``.npz``) without a ROS graph.

The bag has the topics and messages a recording of ``pwl_sim_node`` would have:
``/acceleration``, ``/velocity``, ``/displacement``, ``/force``
(``trajectory_msgs/msg/JointTrajectory``) and ``/pwl_sim_node/truth``
(``sensor_msgs/msg/JointState``, once), the same CDR bytes. Each message is logged at the time
of its last sample (when a real-time node would publish it).

Examples
--------
::

    pwl_simulate --params config/sdof_paper.yaml -o bags/sdof.mcap
    pwl_simulate --params config/mdof3_paper.yaml --noise 0.05 --seed 3 --npz mdof3.npz
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pwl_identifier.errors import ArgumentParser, run_cli
from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_identifier.method.system import DescriptionError
from pwl_identifier.threads import BLAS_THREADS_HELP, limit_blas_threads

from .excitation import ExcitationError
from .messages import (JOINT_STATE_TYPE, SAMPLE_TOPICS, TRAJECTORY_TYPE, encode_messages,
                       encode_truth, sample_times_ns)
from .params import settings_from_parameters, simulator_from_parameters
from .simulation import SimulationError

PROG = 'pwl_simulate'
NODE_NAME = 'pwl_sim_node'
_CHUNK_SECONDS = 1.0


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog=PROG,
        description='Simulate a lumped system with piecewise-linear springs (RK4) and write the '
                    "samples as pwl_sim_node would publish them: to an MCAP bag (rosbag2 "
                    "Jazzy layout) and/or a .npz file. The system, its true values, the "
                    "excitation and the simulator settings come from a ROS 2 parameters YAML "
                    '(see config/*.yaml); the options below override the YAML.')
    p.add_argument('--params', required=True, metavar='FILE.yaml',
                   help='ROS 2 parameters file with the system description, true values, '
                        "'excitation' and the pwl_sim_node settings")
    p.add_argument('-o', '--output', metavar='OUT.mcap',
                   help='MCAP bag to write (overwritten)')
    p.add_argument('--npz', metavar='OUT.npz',
                   help='also (or only) write the samples to this .npz (t, displacement, '
                        'velocity, acceleration, force, dofs, forced, truth_names, '
                        'truth_values; clean_* too when noisy)')
    p.add_argument('--duration', type=float, metavar='S',
                   help="simulated time, s (> 0; overrides 'duration')")
    p.add_argument('--rate', type=float, metavar='HZ', help="sample rate, Hz ('rate_hz')")
    p.add_argument('--noise', type=float, metavar='FRACTION',
                   help="measurement noise std as a fraction of each channel's RMS, "
                        "e.g. 0.05 ('noise')")
    p.add_argument('--seed', type=int, metavar='N', help="seed ('seed')")
    p.add_argument('--samples-per-message', type=int, metavar='N',
                   help="samples per message ('samples_per_message')")
    p.add_argument('--substeps', type=int, metavar='N',
                   help="RK4 steps per sample interval, 0 = default ('substeps')")
    p.add_argument('--plain-rk4', action='store_true',
                   help="plain RK4 through the PWL kinks instead of stepping to every knot "
                        "crossing ('locate_knots: false'; about as fast, about second order)")
    p.add_argument('--blas-threads', type=int, metavar='N',
                   help=f"{BLAS_THREADS_HELP} ('blas_threads')")
    p.add_argument('--node-name', default=NODE_NAME, metavar='NAME',
                   help=f'YAML section applied after /** and the truth topic prefix '
                        f'(default {NODE_NAME})')
    return p


def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not args.output and not args.npz:
        raise CliError('nothing to write: give -o OUT.mcap and/or --npz OUT.npz')
    desc, settings, sim = _load(args)
    writer = _open_writer(args.output) if args.output else None
    n_total = settings.n_samples
    start_ns = int(round(settings.start_time * 1e9))
    chunk_n = max(settings.samples_per_message,
                  settings.samples_per_message
                  * int(_CHUNK_SECONDS * settings.rate_hz // settings.samples_per_message))
    chunks = [] if args.npz else None
    try:
        if writer is not None:
            truth_topic = f'/{args.node_name}/truth'
            _add_channels(writer, truth_topic, settings.qos_depth)
            writer.write(truth_topic, encode_truth(desc, start_ns), start_ns)
        done = 0
        while done < n_total:
            n = min(chunk_n, n_total - done)
            chunk = sim.step(n)
            done += n
            if chunks is not None:
                chunks.append(chunk)
            if writer is not None:
                _write_chunk(writer, chunk, n, settings, start_ns)
    finally:
        if writer is not None:
            writer.close()
    if chunks is not None:
        _save_npz(chunks, args.npz)
    where = ' and '.join(x for x in (args.output, args.npz) if x)
    print(f'{PROG}: {n_total} samples ({settings.duration:g} s at {settings.rate_hz:g} Hz, '
          f"{sim.substeps} RK4 substeps{'' if settings.locate_knots else ' (plain)'}, "
          f'noise {settings.noise:g}) -> {where}')
    return 0


def _load(args):
    """The description, the settings (the file's, overridden by the options) and the
    simulator; bad input raises CliError."""
    try:
        flat = load_parameters_file(args.params, args.node_name)
        desc = load_description(flat)
        settings = settings_from_parameters(
            flat, duration=args.duration, rate_hz=args.rate, noise=args.noise, seed=args.seed,
            samples_per_message=args.samples_per_message, substeps=args.substeps,
            locate_knots=False if args.plain_rk4 else None, blas_threads=args.blas_threads)
        limit_blas_threads(settings.blas_threads)
        if settings.duration <= 0:
            raise CliError("'duration' must be > 0 for a file (0 means run until stopped)")
        sim = simulator_from_parameters(flat, desc, settings)
    except (DescriptionError, ExcitationError, SimulationError) as exc:
        raise CliError(str(exc)) from None
    return desc, settings, sim


def _open_writer(output: str):
    try:
        from pwl_identifier.io.bag import BagWriter
    except ImportError:
        raise CliError('MCAP output needs pwl_identifier.io.bag.BagWriter, which this '
                       'installation lacks; use --npz') from None
    return BagWriter(Path(output))


def _add_channels(writer, truth_topic: str, depth: int) -> None:
    """The truth's and the sample topics' channels, with the node's QoS."""
    sample_qos = {'reliability': 'reliable', 'durability': 'volatile',
                  'history': 'keep_last', 'depth': depth}
    truth_qos = {'reliability': 'reliable', 'durability': 'transient_local',
                 'history': 'keep_last', 'depth': 1}
    writer.add_channel(truth_topic, JOINT_STATE_TYPE, truth_qos)
    for topic in SAMPLE_TOPICS:
        writer.add_channel('/' + topic, TRAJECTORY_TYPE, sample_qos)


def _write_chunk(writer, chunk, n: int, settings, start_ns: int) -> None:
    """The ``n`` samples of ``chunk`` as messages, each logged at its last sample's time."""
    spm = settings.samples_per_message
    for i, (stamp, msgs) in enumerate(encode_messages(chunk, spm, start_ns)):
        last = min(chunk.k0 + (i + 1) * spm, chunk.k0 + n) - 1
        log_ns = int(sample_times_ns(last, 1, settings.rate_hz, start_ns)[0])
        for topic, data in msgs.items():
            writer.write('/' + topic, data, log_ns)


def _save_npz(chunks, path) -> None:
    import numpy as np

    from .simulation import Simulation

    def cat(sims, name):
        return np.concatenate([getattr(s, name) for s in sims])

    first = chunks[0]
    whole = Simulation(cat(chunks, 't'), cat(chunks, 'displacement'), cat(chunks, 'velocity'),
                       cat(chunks, 'acceleration'), cat(chunks, 'force'), first.dofs,
                       first.forced, first.truth, first.rate_hz, first.substeps, first.noise,
                       first.seed, 0, first.noise_std)
    if first.noise > 0:
        cl = [c.clean for c in chunks]
        whole._clean = Simulation(cat(cl, 't'), cat(cl, 'displacement'), cat(cl, 'velocity'),
                                  cat(cl, 'acceleration'), cat(cl, 'force'), first.dofs,
                                  first.forced, first.truth, first.rate_hz, first.substeps)
    try:
        whole.save_npz(path)
    except OSError as exc:
        raise CliError(f'cannot write {path}: {exc.strerror}') from None


def main(argv=None) -> int:
    """Console script ``pwl_simulate`` (exit 2: bad input, 1: internal error; see `errors`)."""
    from pwl_identifier.io.bag import BagError
    return run_cli(PROG, run, argv, input_errors=(CliError, BagError, OSError))


if __name__ == '__main__':
    sys.exit(main())
