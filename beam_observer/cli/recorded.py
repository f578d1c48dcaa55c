"""
The recorded-data commands: replay, record, play, synthesize, recover, identify.

Only ``record`` and ``play`` start ROS (`beam_observer.ros.record_play`, imported
when they run); the others read and write bags without it (`beam_observer.recorded`).
A `BagError`, `ParameterError` or `OSError` is one line and exit status 2.
"""

import json
import os
import sys

from beam_observer.cli.common import (
    add_common, config_values, default_config, Progress, settings)
from beam_observer.config.settings import Settings
from beam_observer.core.errors import ParameterError
from beam_observer.studies.figures import plot_replay
import numpy as np


def _topic_map(items, allowed):
    """``KEY=TOPIC`` items (``outputs=/beam/outputs``) as a dict, keys checked."""
    from beam_observer.recorded.errors import BagError
    out = {}
    for item in items or ():
        key, sep, topic = item.partition('=')
        if not sep or key not in allowed or not topic:
            raise BagError(f'--topics {item}: expected KEY=TOPIC with KEY one of '
                           f'{", ".join(allowed)}')
        out[key] = topic
    return out


def _bag_command(func):
    """Run a bag command: a `BagError`, `ParameterError` or `OSError` is one line, exit 2."""
    from beam_observer.recorded.errors import BagError

    def wrapped(args):
        try:
            return func(args)
        except (BagError, ParameterError) as err:
            print(f'beam-observer: error: {err}', file=sys.stderr)
            return 2
        except OSError as err:         # a file that cannot be written (nothing half written)
            from beam_observer.recorded.errors import one_line
            print(f'beam-observer: error: {one_line(err.strerror or err)}: '
                  f'{one_line(err.filename or "")}', file=sys.stderr)
            return 2
    wrapped.__doc__ = func.__doc__
    return wrapped


def _replay_settings(args, gains=None):
    st = settings(args, **{'modes': args.modes, 'observer.method': args.method})
    gains = args.gains if gains is None else gains
    if gains is not None:
        gains = gains if len(gains) > 1 else list(gains) * st.n_outputs
        st = Settings({**st.values, 'observer.gains': list(gains)})
    return st


def _replay_summary(args, res, st):
    speed = res.bag_seconds / res.wall_seconds if res.wall_seconds > 0 else float('inf')
    print(f'{res.outputs} outputs, {res.inputs} inputs, {res.truths} true_state over '
          f'{res.bag_seconds:.3f} s of bag in {res.wall_seconds:.2f} s ({speed:.0f}x real '
          f'time): {len(res.stamps)} estimates, method {st["observer.method"]}, N = '
          f'{st["modes"]}, {_observer_label(st)}, clock {args.clock}')
    print(rejection_line_of(res))
    last = next((m for m in reversed(res.measures) if m is not None), None)
    if last is not None:
        print(f'last estimate: error_norm_sq {last[0]:.6e}, state_error_sq {last[1]:.6e}, '
              f'deflection_error {last[2]:.3e} m')
    elif res.truths == 0:
        print('no true_state in the bag: no error measures (compare the innovation)')


def _observer_label(st):
    if st['observer.method'] == 'kalman':
        return (f'measurement_sigma {st["observer.kalman.measurement_sigma"]}, '
                f'process_sigma {st["observer.kalman.process_sigma"]:g}')
    return f'gains {st.gains.tolist()}'


def rejection_line_of(res):
    """Return the rejection counters of a replay as one line (`recorded.replay.rejection_line`)."""
    from beam_observer.recorded.replay import rejection_line
    return rejection_line(res)


@_bag_command
def cmd_replay(args):
    """Run the observer node's estimator on a bag's outputs and inputs; write the estimates."""
    from beam_observer.recorded.replay import DEFAULT_TOPICS, replay
    from beam_observer.recorded.writer import write_bag, write_csv
    topics = {**DEFAULT_TOPICS, **_topic_map(args.topics, tuple(DEFAULT_TOPICS))}
    for path in (args.csv, args.bag, args.plot):
        if path and os.path.exists(path):
            raise ParameterError('--csv/--bag/--plot', path, 'a path that does not exist yet '
                                 '(nothing is overwritten)')
    if args.sweep:
        if args.csv or args.bag or args.gains:
            raise ParameterError('--sweep', args.sweep, 'with --plot only (not --csv, --bag, '
                                 '--gains)')
        if not args.plot:
            raise ParameterError('--sweep', args.sweep, 'needs --plot PNG')
    runs = []
    for gamma in args.sweep or [None]:
        st = _replay_settings(args, None if gamma is None else [gamma])
        res = replay(args.bag_in, st, topics, clock=args.clock,
                     progress=Progress(f'replay {args.bag_in}' + (
                         '' if gamma is None else f' gamma={gamma:g}'), args.quiet),
                     truth=not args.no_truth)
        _replay_summary(args, res, st)
        if not res.stamps:
            print(f'beam-observer: error: no estimate computed: none of the {res.outputs} '
                  f'outputs on {topics["outputs"]} could be used ({rejection_line_of(res)}; do '
                  '--config and --modes fit the bag?); nothing written', file=sys.stderr)
            return 2
        runs.append((st, res))
    namespace = topics['outputs'].rsplit('/', 1)[0] or '/'
    if args.csv:
        write_csv(args.csv, res)
        print(f'wrote {args.csv}')
    if args.bag:
        write_bag(args.bag, res, namespace, f'{st["observer.method"]} gains '
                  f'{st.gains.tolist()} N {st["modes"]}')
        print(f'wrote {args.bag}')
    if args.plot:
        plot_replay(args.plot, runs, args.bag_in)
        print(f'wrote {args.plot}')
    return 0


@_bag_command
def cmd_record(args):
    """Record the package's topics (or --topics) into a rosbag2 bag (MCAP)."""
    from beam_observer.recorded.msgtypes import installed_interface
    from beam_observer.recorded.writer import RECORD_TOPICS
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise ParameterError('--duration', args.duration, 'seconds > 0')
    topics = RECORD_TOPICS
    if args.topics:
        topics = {}
        for item in args.topics:
            topic, _, msgtype = item.partition(':')
            known = RECORD_TOPICS.get(topic.rsplit('/', 1)[-1])
            if not (msgtype or known):
                raise ParameterError('--topics', item, 'TOPIC:pkg/msg/Type for a topic that '
                                     "is not one of the package's")
            topics[topic] = msgtype or known
    for msgtype in topics.values():
        installed_interface(msgtype)        # a bad type: one line, before ROS starts
    from beam_observer.ros.record_play import record
    counts = record(args.bag_out, topics, args.namespace, args.duration,
                    use_sim_time=args.use_sim_time)
    print(f'wrote {args.bag_out}: ' + ', '.join(f'{t} {n}' for t, n in counts.items()))
    return 0


@_bag_command
def cmd_play(args):
    """Publish a bag's messages at their recorded times (and /clock with --clock)."""
    from beam_observer.recorded.playback import check_max_gap, check_rate
    if not (np.isfinite(args.delay) and args.delay >= 0):
        raise ParameterError('--delay', args.delay, 'seconds >= 0')
    check_rate(args.rate)                 # one line, before ROS starts
    check_max_gap(args.max_gap)
    from beam_observer.ros.record_play import play
    sent = play(args.bag_in, args.rate, args.clock, topics=args.topics,
                start_wait=args.delay, max_gap=args.max_gap)
    print(f'published {sent} messages')
    return 0


@_bag_command
def cmd_synthesize(args):
    """Run the plant of --config offline (faster than real time) into a bag as record writes."""
    from beam_observer.recorded.synthesize import synthesize
    st = settings(args)
    res = synthesize(st, args.t_end, args.bag_out, args.seed, args.namespace,
                     Progress('synthesize', args.quiet))
    sigma = st['plant.noise.sigma']
    print(f'wrote {args.bag_out}: {res.samples} samples of ' + ', '.join(res.topics)
          + f' over {res.plant_seconds:g} s of plant time at {st["plant.rate"]:g} Hz in '
          f'{res.wall_seconds:.2f} s; plant {st["plant.model"]}, {st["plant.modes"]} modes, '
          f'damping ratio {st["plant.damping_ratio"]:g}, input {st["plant.input.kind"]}, '
          + (f'noise sigma {sigma} seed {res.seed}' if any(s > 0 for s in sigma)
             else 'no noise')
          + (f'; {res.saturated} samples clipped to plant.input_limits' if res.saturated
             else ''))
    return 0


@_bag_command
def cmd_recover(args):
    """Close a bag whose end is missing (a killed recorder): ``mcap recover`` in place."""
    from beam_observer.recorded.recover import recover
    print(recover(args.bag).line())
    return 0


def add_parsers(sub):
    """Add the parser entries of replay, record, play and synthesize."""
    p = sub.add_parser('replay', help="run the observer node's estimator on a rosbag2 bag")
    add_common(p)
    p.add_argument('bag_in', metavar='BAG', help='rosbag2 directory (mcap or sqlite3) or '
                   '.mcap file')
    p.add_argument('--modes', type=int, help='N (default: from the config)')
    p.add_argument('--method', choices=('sampled', 'zoh', 'kalman'),
                   help='observer.method (default: from the config)')
    p.add_argument('--gains', type=float, nargs='+',
                   help='observer.gains (one value: every output)')
    p.add_argument('--clock', choices=('stamp', 'receive'), default='stamp',
                   help='"now" of the estimator: the stamps (every sample in time: default) '
                   "or the bag's receive times on a tick grid at observer.rate")
    p.add_argument('--topics', nargs='+', metavar='KEY=TOPIC',
                   help='outputs=/beam/outputs inputs=/beam/inputs true_state=/beam/true_state')
    p.add_argument('--no-truth', action='store_true', help='ignore true_state')
    p.add_argument('--csv', help='write the estimates (and error measures) as CSV')
    p.add_argument('--bag', help='write a rosbag2 bag (MCAP) with estimate and the measures')
    p.add_argument('--sweep', type=float, nargs='+', metavar='GAMMA',
                   help='one replay per uniform gain, all on one --plot')
    p.add_argument('--plot', help='PNG: the error measures (or the innovation, without '
                   'true_state) against time')
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('record', help="record the package's topics into a rosbag2 bag")
    p.add_argument('bag_out', metavar='BAG', help='bag directory to create')
    p.add_argument('--duration', type=float,
                   help='seconds (default: until Ctrl-C): wall seconds, or with '
                   '--use-sim-time seconds of /clock time from its first valid time')
    p.add_argument('--namespace', default='/beam', help='of the relative topic names')
    p.add_argument('--topics', nargs='+', metavar='TOPIC[:TYPE]',
                   help='topics (default: outputs inputs true_state estimate innovation '
                   'error_norm_sq state_error_sq deflection_error commands)')
    p.add_argument('--use-sim-time', action='store_true',
                   help='receive times from /clock; messages that come before /clock reads '
                   'more than 0 are held and written at its first time (docs/recorded.md)')
    p.set_defaults(func=cmd_record)

    p = sub.add_parser('play', help="publish a bag's topics (ros2 bag play)")
    p.add_argument('bag_in', metavar='BAG')
    p.add_argument('--rate', type=float, default=1.0,
                   help='speed factor, 0.001 to 1000 (default 1)')
    p.add_argument('--clock', action='store_true',
                   help='publish /clock with the bag time (integer ns: each message time '
                   'exactly, never going back)')
    p.add_argument('--max-gap', type=float, default=60.0, metavar='S',
                   help='a jump of more than S seconds of bag time between two messages is '
                   'reported and skipped (default 60)')
    p.add_argument('--topics', nargs='+', help='only these topics')
    p.add_argument('--delay', type=float, default=1.0,
                   help='seconds to wait for subscribers to match before the first message '
                   '(ros2 bag play --delay; default 1)')
    p.set_defaults(func=cmd_play)

    p = sub.add_parser('synthesize', help='run the plant of --config offline into a rosbag2 '
                       'bag (inputs, outputs, true_state, as record writes them)')
    add_common(p)
    p.add_argument('--t-end', type=float, required=True, help='plant time to simulate (s)')
    p.add_argument('-o', '--output', dest='bag_out', required=True, metavar='BAG',
                   help='bag directory to create')
    p.add_argument('--seed', type=int, help='noise seed (default: plant.noise.seed)')
    p.add_argument('--namespace', default='/beam', help='of the topics (default /beam)')
    p.set_defaults(func=cmd_synthesize)

    p = sub.add_parser('recover', help='close a bag whose end is missing (a killed '
                       'recorder; what mcap recover and ros2 bag reindex do)')
    p.add_argument('bag', metavar='BAG', help='rosbag2 directory of MCAP files, or a .mcap')
    p.set_defaults(func=cmd_recover)


# -- identify: the beam's parameters from recorded inputs and outputs (docs/identify.md) ----
def _identify_record(args):
    """Return the `Record` of a bag (``inputs``, ``outputs``) or a CSV (``t, u_..., y_...``)."""
    from beam_observer.studies.identify import read_csv, Record
    if args.data.lower().endswith('.csv'):
        return read_csv(args.data)
    from beam_observer.recorded.signals import held_inputs, read_signals, TOPICS
    topics = {**TOPICS, **_topic_map(args.topics, tuple(TOPICS))}
    sig = read_signals(args.data, topics)
    keep, u = held_inputs(sig['outputs'], sig['inputs'])
    t = (sig['outputs'].stamps[keep] - sig['outputs'].stamps[keep[0]]) / 1e9
    return Record(t, u, sig['outputs'].values[keep], sig['inputs'].names,
                  sig['outputs'].names, str(args.data))


@_bag_command
def cmd_identify(args):
    """Identify the beam's parameters from a recording; write them as a parameter file."""
    from beam_observer.studies import identify as ident
    if os.path.exists(args.output) or (args.plot and os.path.exists(args.plot)):
        raise ParameterError('-o/--plot', args.output if os.path.exists(args.output)
                             else args.plot, 'a path that does not exist yet (nothing is '
                             'overwritten)')
    st = Settings(config_values(args))
    values = dict(st.values)
    free = tuple(args.free or ident.DEFAULT_FREE)
    say = (lambda text: None) if args.quiet else (
        lambda text: print(text, file=sys.stderr, flush=True))
    try:
        record = _identify_record(args)
        record = ident.check_record(record, values, free, rate=args.rate,
                                    input_limits=list(st.input_limits()))
        say(f'identify: {record.t.size} samples at {1 / record.dt:g} Hz '
            f'({record.duration:.3g} s), free: {", ".join(free)}')
        res = ident.identify(record, values, free, modes=args.fit_modes, skip=args.skip,
                             progress=say)
    except ident.IdentifyError as err:
        print(f'beam-observer: error: {args.data}: {err}', file=sys.stderr)
        return 2
    if args.json:
        json.dump({**res.as_dict(), 'data': record.source, 'output': args.output},
                  sys.stdout, indent=1)
        print()
    else:
        print(res.to_text())
    ident.write_parameter_file(args.output, res, record, args.config or default_config())
    print(f'wrote {args.output}', file=sys.stderr if args.json else sys.stdout)
    if args.plot:
        ident.plot_report(args.plot, res, record)
        print(f'wrote {args.plot}', file=sys.stderr if args.json else sys.stdout)
    return 0


def add_identify_parser(sub):
    """Add the parser entry of identify."""
    from beam_observer.studies.identify import DEFAULT_FREE, FIT_MODES
    p = sub.add_parser('identify', help="the beam's parameters from a recording of its "
                       'inputs and outputs (docs/identify.md)')
    add_common(p)
    p.add_argument('data', metavar='BAG', help='rosbag2 bag (inputs, outputs) or a CSV of '
                   't, u_<input>..., y_<output>...')
    p.add_argument('-o', '--output', required=True, help='parameter file to write (the '
                   'identified keys only)')
    p.add_argument('--free', nargs='+', metavar='KEY', help='the keys to identify (default: '
                   + ' '.join(DEFAULT_FREE) + '; also beam.body_position, '
                   'beam.sensor_positions[i], ...)')
    p.add_argument('--skip', type=float, default=0.0, help='seconds at the start left out '
                   'of the fit (default 0: the initial state is fitted)')
    p.add_argument('--fit-modes', type=int, default=FIT_MODES, help='modes of the fitting '
                   f'model (default {FIT_MODES})')
    p.add_argument('--rate', type=float, help='the rate the data must have (Hz; default: '
                   'any even rate)')
    p.add_argument('--topics', nargs='+', metavar='KEY=TOPIC',
                   help='outputs=/beam/outputs inputs=/beam/inputs')
    p.add_argument('--plot', help='write the report PNG')
    p.add_argument('--json', action='store_true', help='the result as JSON on stdout')
    p.set_defaults(func=cmd_identify)
