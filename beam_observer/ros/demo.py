"""
``make demo``: the three nodes as separate processes, as the launch file starts them.

Runs ``plant_node``, ``observer_node`` and ``monitor_node`` in namespace
``/beam`` with ``--params-file config/beam.yaml``, on simulated time driven by
the plant (``/clock`` at ``--rtf`` times real time), on a private
``ROS_DOMAIN_ID``.  The observer runs with ``observer.publish: sample``: the
same sampled observer at ``observer.rate``, but each sample's corrected
estimate is published as it is folded in, so the monitor sees the error at
every sample from ``t = 0`` on (with the default ``timer`` a lagging observer
folds the first two samples in one tick and publishes only the second: the
paper's start would be missing from the record).  Prints one line per
simulated second (t, ||e||^2, orders of magnitude fallen, state_error_sq),
then a summary with the floor reached and the observer's achieved rate,
writes ``demo_error.png`` and stops every process it started.

The executables are found as ``ros2 run`` finds them
(`beam_observer.ros.executables.find_executable`): a sourced workspace's
``install/beam_observer/lib/beam_observer/`` first, then the virtual
environment of ``make demo``.

``make demo-control`` (``--control``): the four nodes, the controller
included, from the paper's start in free vibration (``plant.input.kind:
command``: no disturbance, only the controller's commands), twice: first
without the controller (open loop), then with it.  Each run prints the
beam's vibration energy ``E = |z|^2 / 2`` (from ``true_state``: every plant
mode, in J for the mass-normalised modes) and the energy of plant modes 1-4
once per simulated second, then both side by side, the controller's
diagnostics (commands, clipped, its spillover check) and writes
``demo_control.png`` with both energies.  With ``--composed`` each run is
one ``composed_node`` process (`beam_observer.ros.composed`: the nodes on
one executor, the estimate handed to the controller without DDS) instead
of one process per node.
"""

import argparse
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
from beam_observer.ros.executables import find_executable
from beam_observer.ros.messages import stamp_to_ns

EXECUTABLES = ('plant_node', 'observer_node', 'monitor_node')
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _rtf(text):
    """Check ``--rtf`` as the plant checks ``plant.real_time_factor`` (one line if not)."""
    from beam_observer.config.settings import coerce
    from beam_observer.recorded.errors import one_line
    try:
        return coerce('plant.real_time_factor', float(text))
    except ValueError as err:        # float() or the range (ParameterError)
        raise argparse.ArgumentTypeError(one_line(err)) from None


def _parse(argv):
    p = argparse.ArgumentParser(prog='beam-observer demo', description=__doc__.split('\n')[1])
    p.add_argument('--config', default=os.path.join(ROOT, 'config', 'beam.yaml'))
    p.add_argument('--t-end', type=float, default=20.0, help='simulated seconds')
    p.add_argument('--rtf', type=_rtf, default=1.0,
                   help='real-time factor of the plant (plant.real_time_factor)')
    p.add_argument('--plot', default='demo_error.png')
    p.add_argument('--timeout', type=float, default=180.0, help='wall seconds before giving up')
    p.add_argument('--control', action='store_true',
                   help='free vibration without, then with controller_node (make demo-control)')
    p.add_argument('--composed', action='store_true',
                   help='--control: the nodes of each run as one composed_node process')
    p.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='--control: a parameter for every node (e.g. controller.limits:=[20.0])')
    return p.parse_args(argv)


def main(argv=None):
    """Run the demo; return 0 on success, 1 if the pipeline did not deliver."""
    args = _parse(argv)
    if args.control:
        return control_main(args)
    domain, logdir, env = private_environment()
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    ros_args = ['-r', '__ns:=/beam', '--params-file', args.config,
                '-p', 'use_sim_time:=true']
    # The plant waits for the observer's and the monitor's subscriptions before its first
    # sample (plant.wait_for_subscribers): the error is seen from t = 0, the paper's start.
    extra = {'plant_node': ['-p', 'plant.publish_clock:=true',
                            '-p', f'plant.real_time_factor:={args.rtf}',
                            '-p', 'plant.wait_for_subscribers:=1'],
             # every sample's estimate, the one at t = 0 included (a timer tick on simulated
             # time may fold t = 0 and t = h together and publish only t = h)
             'observer_node': ['-p', 'observer.publish:=sample']}
    print(f'demo: ROS_DOMAIN_ID={domain}, logs in {logdir}; starting '
          + ', '.join(EXECUTABLES) + f' (sim time at {args.rtf:g}x real time)', flush=True)
    try:
        exes = {name: find_executable(name) for name in EXECUTABLES}  # as `ros2 run` does
    except FileNotFoundError as exc:
        print(f'demo: {exc}; `make demo` installs the package', file=sys.stderr)
        return 1
    procs, logs = [], []

    def launch(name):
        log = open(os.path.join(logdir, f'{name}.log'), 'w')
        logs.append(log)
        procs.append(subprocess.Popen([exes[name], '--ros-args', *ros_args,
                                       *extra.get(name, [])],
                                      env=env, stdout=log, stderr=subprocess.STDOUT))

    # The plant drives simulated time from the moment it starts, so it starts last,
    # once the observer and the monitor are up and this listener sees the error topic
    # (on a loaded machine the nodes take seconds to start: the first simulated
    # seconds would otherwise pass before anyone listens).
    for name in EXECUTABLES:
        if name != 'plant_node':
            launch(name)
    rclpy.init()
    node = rclpy.create_node('demo_listener', namespace='/beam',
                             parameter_overrides=[Parameter('use_sim_time', value=True)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    series = []
    diag = {}
    state_sq = []          # state_error_sq, published beside error at the same stamps

    def on_error(msg):
        e2 = float(np.sum(np.square(msg.position)) + np.sum(np.square(msg.velocity)))
        series.append((stamp_to_ns(msg.header.stamp) / 1e9, e2))

    def on_diag(msg):
        for st in msg.status:
            diag[st.name] = {kv.key: kv.value for kv in st.values}

    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, 'error', on_error, reliable)
    node.create_subscription(Float64, 'state_error_sq', lambda m: state_sq.append(m.data),
                             reliable)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)

    def ready():
        return (node.count_subscribers('outputs') >= 1 and node.count_subscribers('true_state')
                >= 1 and node.count_publishers('estimate') >= 1
                and node.count_publishers('error') >= 1)

    start = time.monotonic()
    next_report = 0.0              # a line at the first match (t = 0: the paper's start)
    status = 0
    n_end = 0
    try:
        while not ready():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - start > args.timeout or any(p.poll() is not None for p in procs):
                print('demo: observer and monitor did not start; see the logs in ' + logdir,
                      file=sys.stderr)
                return 1
        launch('plant_node')
        start = time.monotonic()
        while True:
            executor.spin_once(timeout_sec=0.05)
            if series and state_sq:
                t, e2 = series[-1]
                if t >= next_report:
                    e0 = series[0][1]
                    fallen = math.log10(e0 / e2) if e2 > 0 else math.inf
                    # the k-th state_error_sq and the k-th error are of the same match
                    k = min(len(series), len(state_sq)) - 1
                    print(f't = {t:5.1f} s   ||e||^2 = {e2:10.3e}   orders fallen {fallen:5.1f}'
                          f'   state_error_sq = {state_sq[k]:10.3e}', flush=True)
                    # one line per simulated second; a first match later than 1 s (the
                    # reliable input stream repaired at start-up) prints once, not per second
                    next_report = math.floor(t) + 1.0
                if t >= args.t_end:
                    break
            if time.monotonic() - start > args.timeout or any(p.poll() is not None for p in procs):
                print('demo: pipeline stopped delivering; see the logs in ' + logdir,
                      file=sys.stderr)
                status = 1
                break
        wall = time.monotonic() - start
        # The summary covers the same interval as `wall`; the drain below is only
        # there to receive one more diagnostics report.
        n_end = len(series)
        _drain(executor)
    finally:
        codes = _close(node, executor, procs, logs)
    if n_end == 0:
        print('demo: no error samples received', file=sys.stderr)
        return 1
    t = np.array([s[0] for s in series[:n_end]])
    e = np.array([s[1] for s in series[:n_end]])
    span = t[-1] - t[0]
    obs = next((v for k, v in diag.items() if k.endswith('observer_node: rate')), {})
    offline = offline_run(args.config, t[-1])
    print('--- summary ---')
    print(f'simulated {span:.2f} s in {wall:.1f} s wall; {len(e)} matched estimates')
    _print_start(t, e, offline)
    print(f'||e||^2: {e[0]:.3e} -> {e[-1]:.3e}, {math.log10(e[0] / e[-1]):.1f} orders of '
          f'magnitude from the first matched error (t = {t[0]:.3f} s)')
    _print_floor(e, np.array(state_sq[:n_end]), diag)
    if offline is not None:
        orders = math.log10(offline['e'][0] / offline['floor'])
        print(f'offline (the same plant and observer in one process, no DDS): floor '
              f'||e||^2 = {offline["floor"]:.3e}, {orders:.1f} orders below the start')
    if obs:
        print(f'observer rate: {float(obs["achieved_hz"]):.1f} Hz achieved (sim time), '
              f'{float(obs["achieved_wall_hz"]):.1f} Hz wall, {obs["requested_hz"]} Hz '
              f'requested; {obs["samples_processed"]} samples processed')
    print(f'processes stopped with exit codes {codes}')
    from beam_observer.studies.figures import plot_demo
    plot_demo(args.plot, t, e, offline)
    print(f'wrote {args.plot}')
    return status if all(c == 0 for c in codes) else 1


def offline_run(config, t_end, record_every=10):
    """
    Run the demo's plant and observer offline (`simulate_spillover`): the live run's reference.

    The settings of `config` (the observer node's view: ``beam.*``,
    ``modes``, ``observer.*``, ``plant.*``), the same paper's start, input
    and rates, stepped in one process without DDS.

    Returns
    -------
    dict or None
        ``t`` (s), ``e`` (``||e_N||^2``; ``e[0]`` is the initial guess's
        error ``|z_N(0)|^2``, before the first correction), ``first`` (the
        error after the first sample is folded in: what the monitor's first
        match at ``t = 0`` shows) and ``floor`` (median of the last third);
        None if the settings do not build (the live run still reports).

    """
    import numpy as np
    from beam_observer.config.settings import load_parameter_file, Settings
    from beam_observer.core.errors import ParameterError
    from beam_observer.core.estimator import make_observer
    from beam_observer.core.projection import build_plant
    from beam_observer.studies.spillover import floor, simulate_spillover
    try:
        st = Settings(load_parameter_file(config, 'plant_node'))
        dt = 1.0 / st['plant.rate']
        if abs(st['observer.rate'] * dt - 1.0) > 1e-9:
            return None              # the offline twin steps both at one rate
        setup = build_plant(st, dt, st['plant.initial_condition'])
        system = st.system()
        observer = make_observer(system, st)
        first = make_observer(system, st)
        n = system.n_modes
        z = setup.true_state()
        half = z.size // 2
        first.correct(setup.plant.output())
        e1 = np.concatenate([z[:n], z[half:half + n]]) - first.state
        t, e, _, _ = simulate_spillover(setup, observer, int(round(t_end / dt)),
                                        [st.input_signal()], record_every)
    except (ParameterError, ValueError, KeyError):
        return None
    return {'t': t, 'e': e, 'first': float(e1 @ e1), 'floor': floor(e)}


def _print_start(t, e, offline):
    """Say where the live record starts: at t = 0 with the initial error, or later."""
    if offline is None:
        print(f'first matched error at t = {t[0]:.3f} s: ||e||^2 = {e[0]:.3e}')
        return
    print(f"first matched error at t = {t[0]:.3f} s: ||e||^2 = {e[0]:.3e}; the paper's start "
          f'(the initial guess) has {offline["e"][0]:.3e}, {offline["first"]:.3e} once the '
          'sample at t = 0 is folded in'
          + ('' if t[0] == 0 else " (the live record misses the start: see the plant's log)"))


def _print_floor(e, state_sq, diag):
    """Say what floor the error reached: median of the last third, and why it is there."""
    from beam_observer.studies.spillover import floor
    mon = next((v for k, v in diag.items() if k.endswith('monitor_node: error')), {})
    share = mon.get('share_beyond_mode_n', 'nan')
    print(f'floor (median of the last third): ||e||^2 = {floor(e):.3e} '
          f'({math.log10(e[0] / floor(e)):.1f} orders below the start), state_error_sq = '
          + (f'{floor(state_sq):.3e}' if state_sq.size else 'nan')
          + f'; share of state_error_sq beyond mode N: {share}')
    print('(the plant has more modes than the observer: the error stops at the spillover '
          'floor, see docs/spillover.md; plant.modes = modes gives the matched case, which '
          'falls to round-off)')


CONTROL_EXECUTABLES = ('observer_node', 'monitor_node', 'controller_node', 'plant_node')


def private_environment(domain=None, prefix='beam_observer_demo_'):
    """
    Put this process on a private ROS domain (local discovery, its own log folder).

    Parameters
    ----------
    domain : int, optional
        The ``ROS_DOMAIN_ID``; default ``$ROS_DOMAIN_ID``, else a random one in 1..100.
    prefix : str
        Of the temporary log folder.

    Returns
    -------
    (int, str, dict)
        The domain, the log folder and the environment for the child processes
        (this process's ``os.environ`` is updated to match).

    """
    if domain is None:
        domain = int(os.environ.get('ROS_DOMAIN_ID') or random.randint(1, 100))
    logdir = tempfile.mkdtemp(prefix=prefix)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=logdir, PYTHONUNBUFFERED='1')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                           'ROS_LOG_DIR')})
    return domain, logdir, env


def stop_processes(procs, logs):
    """SIGINT every process (SIGKILL after 10 s), close their logs; return the exit codes."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    for log in logs:
        log.close()
    return [p.returncode for p in procs]


def _drain(executor, seconds=2.5):
    """Spin for `seconds` more (one more diagnostics period)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def _close(node, executor, procs, logs):
    """Stop the processes, destroy the listener, shut rclpy down; return the exit codes."""
    import rclpy
    codes = stop_processes(procs, logs)
    node.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown()
    return codes


def _control_run(args, exes, env, logdir, label, with_controller):
    """
    One free-vibration run of `args.t_end` simulated seconds; return its record.

    Returns
    -------
    dict
        ``t`` (s), ``energy`` and ``energy_1_4`` (J) per ``true_state``
        sample, ``codes`` (exit codes), ``diag`` (the last diagnostics per
        status name), ``wall`` (s), ``ok``.

    """
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    names = [n for n in CONTROL_EXECUTABLES if with_controller or n != 'controller_node']
    params = ['-p', 'plant.input.kind:=command', '-p', 'observer.publish:=sample']
    for item in args.param:
        params += ['-p', item]
    ros_args = ['-r', '__ns:=/beam', '--params-file', args.config, '-p', 'use_sim_time:=true',
                *params]
    extra = {'plant_node': ['-p', 'plant.publish_clock:=true',
                            '-p', f'plant.real_time_factor:={args.rtf}']}
    procs, logs = [], []
    rclpy.init()
    node = rclpy.create_node('demo_listener', namespace='/beam',
                             parameter_overrides=[Parameter('use_sim_time', value=True)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    t, energy, low = [], [], []
    diag = {}

    def on_true(msg):
        x, v = np.asarray(msg.position), np.asarray(msg.velocity)
        t.append(stamp_to_ns(msg.header.stamp) / 1e9)
        energy.append(0.5 * float(x @ x + v @ v))
        low.append(0.5 * float(x[:4] @ x[:4] + v[:4] @ v[:4]))

    def on_diag(msg):
        for st in msg.status:
            diag[st.name] = (st.message, {kv.key: kv.value for kv in st.values})

    node.create_subscription(JointState, 'true_state', on_true, qos_profile_sensor_data)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)

    def launch(name):
        log = open(os.path.join(logdir, f'{label}_{name}.log'), 'w')
        logs.append(log)
        if name == 'composed_node':     # every node, the plant's -p too (only it reads them)
            command = [exes[name], *(n.removesuffix('_node') for n in names), '--ros-args',
                       *ros_args, *extra['plant_node']]
        else:
            command = [exes[name], '--ros-args', *ros_args, *extra.get(name, [])]
        procs.append(subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT))

    def ready():
        if args.composed:       # the plant is built last: its publisher says all are up
            return node.count_publishers('true_state') >= 1
        return (node.count_subscribers('outputs') >= 1
                and node.count_publishers('estimate') >= 1
                and (not with_controller or node.count_subscribers('estimate') >= 2))

    print(f'--- {label}: ' + ', '.join(names) + f', {args.t_end:g} s of free vibration from '
          "the paper's start ---", flush=True)
    start = time.monotonic()
    ok = True
    try:
        for name in ['composed_node'] if args.composed else names:
            if name != 'plant_node':
                launch(name)
        while not ready():     # the plant (and simulated time) starts when the rest is up
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - start > args.timeout or any(
                    p.poll() is not None for p in procs):
                print(f'demo: {label}: the nodes did not start; see the logs in {logdir}',
                      file=sys.stderr)
                return {'ok': False, 'codes': stop_processes(procs, logs)}
        if not args.composed:
            launch('plant_node')
        start = time.monotonic()
        next_report = 0.0
        while True:
            executor.spin_once(timeout_sec=0.05)
            if t and t[-1] >= next_report:
                print(f'{label}: t = {t[-1]:5.1f} s   E = {energy[-1]:10.4e} J   modes 1-4: '
                      f'{low[-1]:10.4e} J', flush=True)
                next_report = math.floor(t[-1]) + 1.0
            if t and t[-1] >= args.t_end:
                break
            if time.monotonic() - start > args.timeout or any(
                    p.poll() is not None for p in procs):
                print(f'demo: {label}: the pipeline stopped delivering; see the logs in '
                      + logdir, file=sys.stderr)
                ok = False
                break
        wall = time.monotonic() - start
        _drain(executor)
    finally:
        codes = _close(node, executor, procs, logs)
    return {'ok': ok, 'codes': codes, 't': np.array(t), 'energy': np.array(energy),
            'energy_1_4': np.array(low), 'diag': diag, 'wall': wall}


def _start_energy(args):
    """
    Return the plant's energy at t = 0 from the model: the paper's start on its modes.

    The first ``true_state`` sample this listener receives may be later than
    t = 0 (discovery of the plant's publisher); the start is known exactly.
    Returns ``(E, E of modes 1-4)`` in J, or NaNs if the settings do not
    build a modal plant.
    """
    import numpy as np
    import yaml
    from beam_observer.core.errors import ParameterError
    from beam_observer.core.projection import paper_start
    from beam_observer.config.settings import load_parameter_file, Settings
    try:
        values = load_parameter_file(args.config, 'plant_node')
        for item in args.param:
            name, _, text = item.partition(':=')
            values[name] = yaml.safe_load(text)
        st = Settings(values)
        omega = st.plant_system().omega
        z0 = np.asarray(paper_start(omega, st['plant.modes']), dtype=float)
    except (ParameterError, ValueError, KeyError, yaml.YAMLError):
        return float('nan'), float('nan')
    n = z0.size // 2
    xi, eta = z0[:n], z0[n:]
    return 0.5 * float(xi @ xi + eta @ eta), 0.5 * float(xi[:4] @ xi[:4] + eta[:4] @ eta[:4])


def _at(run, second):
    """Energies at the first sample at or after `second` (NaN if none)."""
    import numpy as np
    k = np.searchsorted(run['t'], second)
    if k >= len(run['t']):
        return float('nan'), float('nan')
    return run['energy'][k], run['energy_1_4'][k]


def control_main(args):
    """``--control``: open loop, then closed loop; the energies side by side and a plot."""
    domain, logdir, env = private_environment()
    if args.plot == 'demo_error.png':
        args.plot = 'demo_control.png'
    print(f'demo: ROS_DOMAIN_ID={domain}, logs in {logdir}; sim time at {args.rtf:g}x real '
          'time', flush=True)
    try:
        exes = {name: find_executable(name) for name in CONTROL_EXECUTABLES
                + (('composed_node',) if args.composed else ())}
    except FileNotFoundError as exc:
        print(f'demo: {exc}; `make demo-control` installs the package', file=sys.stderr)
        return 1
    runs = {}
    for label, with_controller in (('open loop', False), ('controlled', True)):
        runs[label] = run = _control_run(args, exes, env, logdir, label, with_controller)
        if not run['ok'] or 't' not in run or not len(run['t']):
            print(f'demo: {label}: no true_state received (exit codes {run["codes"]}); see '
                  f'the logs in {logdir}', file=sys.stderr)
            return 1
    open_, closed = runs['open loop'], runs['controlled']
    e0, l0 = _start_energy(args)
    if not math.isfinite(e0):           # not a modal plant: the first sample received
        e0, l0 = closed['energy'][0], closed['energy_1_4'][0]
    print('--- summary: vibration energy E = |z|^2 / 2 (J), every plant mode and modes 1-4 ---')
    print('   t (s)   open loop E   controlled E   open 1-4     controlled 1-4')
    print(f"  start   {e0:11.4e}   {e0:12.4e}   {l0:10.4e}   {l0:12.4e}   (the paper's start, "
          'from the model)')
    for second in range(1, int(math.floor(args.t_end)) + 1):
        (eo, lo), (ec, lc) = _at(open_, second), _at(closed, second)
        print(f'  {second:5d}   {eo:11.4e}   {ec:12.4e}   {lo:10.4e}   {lc:12.4e}')
    for horizon in (2.0, args.t_end):
        ec, lc = _at(closed, horizon)
        eo, lo = _at(open_, horizon)
        if math.isfinite(ec):
            print(f'after {horizon:g} s: controlled E fell {e0 / ec:.3g}x (modes 1-4: '
                  f'{l0 / lc:.3g}x); open loop {e0 / eo:.3g}x (modes 1-4: {l0 / lo:.3g}x)')
    for key, (message, values) in sorted(closed['diag'].items()):
        if 'controller_node' in key:
            print(f'{key}: {message}')
    plant = next((m for k, (m, v) in closed['diag'].items()
                  if k.endswith('plant_node: commands')), None)
    if plant:
        print(f'plant: {plant}')
    codes = open_['codes'] + closed['codes']
    print(f'processes stopped with exit codes {codes}')
    from beam_observer.studies.figures import plot_control_demo
    plot_control_demo(args.plot, runs)
    print(f'wrote {args.plot}')
    return 0 if all(c == 0 for c in codes) else 1


if __name__ == '__main__':
    sys.exit(main())
