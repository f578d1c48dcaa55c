"""
The closed loop's goals of issue 14 measured live, through the ROS nodes, beside the offline study.

Runs ``plant_node``, ``observer_node``, ``monitor_node`` and ``controller_node``
in one process (`beam_observer.testing.Pipeline`, real rclpy and DDS) on
simulated time that the plant drives at ``--rtf`` times real time (slower
than real time, so that each command reaches the plant before its next
sample: the one-sample delay the design assumes; the controller's own
counters say whether it did), and records the plant's ``true_state``
(xi in ``position``, eta in ``velocity``, all ``plant.modes`` modes).

(a) Under the default 2 Hz, 1 N sine on the body force (``plant.input``),
    from rest (``plant.initial_condition: zero``): RMS body displacement
    ``w(l0) = sum_j W_j(l0) xi_j / omega_j`` (`control_study.body_displacement`)
    over the samples stamped in ``[0, --sine-seconds)``, open loop
    (``controller.enabled: false``) and closed loop, and their ratio.
(b) Free vibration from the paper's start with the controller on: the
    energy of plant modes 1-4 and of modes N+1..NP (`core.control.modal_energies`)
    at 0, 10, .., ``--free-seconds`` s, the generator off
    (``plant.input.kind: command``).

Both on ``modes`` = 16, ``plant.modes`` = 100, ``plant.damping_ratio`` = 0.002
(the default design is refused by the spillover check on the lossless beam).
The offline prediction for the same settings is computed in the same run
with the classes (`control_study._free_and_forced` for the RMS, as
``beam-observer control --study``; `simulate_closed_loop` for the long run,
as ``plot_long_run``; one-sample delay, inputs clipped at the limits).
Usage::

    .venv/bin/python bench/bench_control_live.py                    # about 7 min
    .venv/bin/python bench/bench_control_live.py --free-seconds 10 --rtf 0.5

Not a ``run.py`` row and not a test: it takes minutes and its live numbers
depend on the machine keeping up.  The machine is shared: the load average
is printed beside the numbers.
"""

import argparse
import os
import sys
import tempfile
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
import numpy as np

NODES = ('plant', 'observer', 'monitor', 'controller')


def _parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--rtf', type=float, default=0.2, help='plant.real_time_factor')
    p.add_argument('--sine-seconds', type=float, default=10.0)
    p.add_argument('--free-seconds', type=float, default=60.0)
    p.add_argument('--modes', type=int, default=16)
    p.add_argument('--plant-modes', type=int, default=100)
    p.add_argument('--damping-ratio', type=float, default=0.002)
    p.add_argument('--domain', type=int, default=99, help='ROS_DOMAIN_ID')
    p.add_argument('--skip', choices=('sine', 'free'), action='append', default=[])
    return p.parse_args(argv)


def _load():
    with open('/proc/loadavg') as f:
        return ' '.join(f.read().split()[:3])


def _stamp(m):
    return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec


def _facts(pipe):
    """Return the controller's and the plant's counters after a run."""
    out = {'plant_clipped_commands': pipe.plant.clipped_commands,
           'plant_timed_out_commands': getattr(pipe.plant, 'timed_out_commands', None),
           'plant_steps': getattr(pipe.plant, 'step_index', None)}
    ctl = pipe.nodes.get('controller')
    if ctl is not None:
        n = max(ctl.commands, 1)
        out.update(estimates=ctl.estimates, commands=ctl.commands, zeros_sent=ctl.zeros_sent,
                   behind=ctl.behind, late=ctl.late, max_periods=ctl.max_periods,
                   mean_lag_ms=1e3 * ctl.lag_sum_ns / n / 1e9,
                   max_lag_ms=1e3 * ctl.max_lag_ns / 1e9, stale_events=ctl.stale_events,
                   clipped=ctl.clipped, rejected=ctl.rejected)
    return out


def _applied(commands, inputs, dt):
    """
    Count, per command ``c_k``, the plant step that applied it (from ``inputs``).

    Compared on the piezo channels (1..), which carry no generator: ``u_j``
    equal to ``c_k`` there means the command was in force over
    ``[t_j, t_j+1)``.  Returns the count of commands first applied at
    ``d = 1`` (``j = k + 1``, the design), ``d = 2``, ``d >= 3``, and never
    (superseded by the next command before a step; the last five commands
    of the run are left out).
    """
    by_step = {int(round(t / dt)): u[1:] for t, u in inputs}
    counts = {'applied_d1': 0, 'applied_d2': 0, 'applied_d3+': 0, 'never_applied': 0}
    for t, c in commands:
        k = int(round(t / dt))
        if k + 5 not in by_step:
            continue            # the run ended before it could be applied
        for d in range(1, 6):
            if by_step.get(k + d) == c[1:]:
                key = 'applied_d1' if d == 1 else 'applied_d2' if d == 2 else 'applied_d3+'
                counts[key] += 1
                break
        else:
            counts['never_applied'] += 1
    return counts


def _run(context, overrides, namespace, transform, seconds, rtf, controller):
    """Run the four nodes until true_state reaches `seconds` (sim time); return records, facts."""
    from beam_observer.testing import Pipeline
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    wall = time.monotonic()
    load0 = _load()
    with Pipeline(context, overrides, namespace=namespace, nodes=NODES,
                  plant={'plant.real_time_factor': rtf}, controller=controller) as pipe:
        rec = pipe.record('true_state', JointState, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT), transform=transform)
        # the stamp of the output each command answers: the first one, and any gap
        cmd = pipe.record('commands_stamped', JointState, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE),
            transform=lambda m: (_stamp(m), tuple(m.effort)))
        # the input the plant applied over [t_k, t_k+1): which command it holds
        applied = pipe.record('inputs', JointState, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT),
            transform=lambda m: (_stamp(m), tuple(m.effort)))
        ok = pipe.spin_until(lambda: len(rec) and rec[-1][0] >= seconds,
                             20.0 + 4.0 * seconds / rtf)
        facts = _facts(pipe)
        stamps = np.array([c[0] for c in cmd.messages])
        if stamps.size:
            facts.update(_applied(cmd.messages, applied.messages, pipe.plant.dt_ns * 1e-9))
            step = np.round(np.diff(stamps) * 1e3).astype(int)    # in ms (1 kHz default)
            facts.update(first_command_stamp=float(stamps[0]), commands_seen=int(stamps.size),
                         command_stamp_gaps=int(np.count_nonzero(step != 1)))
    facts.update(reached=ok, wall_s=time.monotonic() - wall, load_start=load0,
                 load_end=_load())
    return list(rec.messages), facts


def _rms_live(rows, seconds, dt):
    t = np.array([r[0] for r in rows])
    w = np.array([r[1] for r in rows])
    keep = t < seconds - 0.5 * dt
    expected = int(round(seconds / dt))
    return float(np.sqrt(np.mean(w[keep] ** 2))), int(keep.sum()), expected, float(t.min())


def main(argv=None):
    args = _parse(argv)
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='bench_control_live_'))
    import rclpy
    from beam_observer.config.settings import Settings
    from beam_observer.core.control import (
        DEFAULT_MODE_WEIGHTS, default_input_weights, design_lqr, modal_energies)
    from beam_observer.core.observer import Observer
    from beam_observer.core.plant import ModalPlant
    from beam_observer.core.projection import paper_start
    from beam_observer.studies.control_study import (
        _free_and_forced, body_displacement, simulate_closed_loop)

    n, npl, zeta = args.modes, args.plant_modes, args.damping_ratio
    base = {'modes': n, 'plant.modes': npl, 'plant.damping_ratio': zeta,
            'beam.damping_ratio': zeta,
            'observer.publish': 'sample'}
    st = Settings({k: v for k, v in base.items() if k != 'observer.publish'})
    dt = 1.0 / st['observer.rate']
    plant_system = st.plant_system(npl)
    observer_system = st.system(n)
    limits = st.input_limits()
    # as controller_node designs it: on the model's damping (beam.damping_ratio = zeta)
    k_gain = design_lqr(observer_system, dt, DEFAULT_MODE_WEIGHTS,
                        default_input_weights(plant_system.n_inputs, limits.tolist()),
                        damping_ratio=zeta)
    low = list(range(4))
    high = list(range(n, npl))
    times = [float(x) for x in np.arange(0.0, args.free_seconds + 1e-9, 10.0)]
    print(f'# bench_control_live: N = {n}, plant.modes = {npl}, zeta = {zeta:g}, '
          f'{st["observer.rate"]:g} Hz, rtf {args.rtf:g}, load at start {_load()}',
          flush=True)

    # ---- offline, the same settings ----------------------------------------------------
    off = {}
    t0 = time.monotonic()
    if 'sine' not in args.skip:
        sine = st.input_signal()
        for label, gain in (('open', np.zeros_like(k_gain)), ('closed', k_gain)):
            r = _free_and_forced(plant_system, observer_system, st.gains, gain, dt, limits,
                                 zeta, (0.0,), sine, args.sine_seconds, low, model_zeta=zeta)
            off[label] = r['rms']
        print(f'offline RMS w(l0): open {off["open"]:.4g} m, closed {off["closed"]:.4g} m '
              f'({time.monotonic() - t0:.0f} s)', flush=True)
    if 'free' not in args.skip:
        t0 = time.monotonic()
        plant = ModalPlant(plant_system, dt, paper_start(plant_system.omega),
                           damping_ratio=zeta)
        tt, _, _, e, _ = simulate_closed_loop(
            plant, Observer(observer_system, st.gains, dt, damping_ratio=zeta), k_gain,
            int(round(args.free_seconds / dt)), limits=limits, record=range(npl))
        at = [int(round(x / dt)) for x in times]
        off['low'] = [float(e[i, :4].sum()) for i in at]
        off['high'] = [float(e[i, n:].sum()) for i in at]
        print(f'offline free run done ({time.monotonic() - t0:.0f} s)', flush=True)

    # ---- live ---------------------------------------------------------------------------
    context = rclpy.Context()
    context.init(domain_id=args.domain)
    live = {}
    try:
        if 'sine' not in args.skip:
            def w_of(m):
                return (_stamp(m), float(body_displacement(plant_system, m.position)))
            sine_over = {**base, 'plant.initial_condition': 'zero'}
            for label, enabled in (('open', False), ('closed', True)):
                rows, facts = _run(context, sine_over, f'live_{label}', w_of,
                                   args.sine_seconds, args.rtf, {'controller.enabled': enabled})
                rms, got, expected, first = _rms_live(rows, args.sine_seconds, dt)
                live[label] = rms
                live[label + '_facts'] = dict(facts, samples=got, expected=expected,
                                              first_stamp=first)
                print(f'live {label}: RMS w(l0) {rms:.4g} m from {got}/{expected} samples '
                      f'(first at {first:g} s); {facts}', flush=True)
        if 'free' not in args.skip:
            marks = {int(round(x / dt)) for x in times}

            def energies(m):
                t = _stamp(m)
                if int(round(t / dt)) not in marks:
                    return (t, None, None)
                e = modal_energies(np.asarray(m.position), np.asarray(m.velocity))
                return (t, float(e[low].sum()), float(e[high].sum()))
            # no generator: the plant's input is the controller's command alone (offline: same)
            free_over = {**base, 'plant.input.kind': 'command'}
            rows, facts = _run(context, free_over, 'live_free', energies, args.free_seconds,
                               args.rtf, {})
            got = {int(round(r[0] / dt)): r for r in rows if r[1] is not None}
            live['low'] = [got[i][1] if i in got else float('nan') for i in
                           (int(round(x / dt)) for x in times)]
            live['high'] = [got[i][2] if i in got else float('nan') for i in
                            (int(round(x / dt)) for x in times)]
            live['free_facts'] = dict(facts, samples=len(rows),
                                      expected=int(round(args.free_seconds / dt)) + 1)
            print(f'live free run: {facts}', flush=True)
    finally:
        context.try_shutdown()

    # ---- the table ----------------------------------------------------------------------
    print()
    print('| quantity | live (ROS nodes) | offline (classes) | live / offline |')
    print('|---|---|---|---|')
    if 'sine' not in args.skip:
        for label in ('open', 'closed'):
            print(f'| (a) RMS w(l0) {label} loop, {args.sine_seconds:g} s (m) | '
                  f'{live[label]:.4g} | {off[label]:.4g} | {live[label] / off[label]:.4f} |')
        ratio_l, ratio_o = live['open'] / live['closed'], off['open'] / off['closed']
        print(f'| (a) reduction open / closed (goal >= 5x) | {ratio_l:.3g}x | {ratio_o:.3g}x | '
              f'{ratio_l / ratio_o:.4f} |')
    if 'free' not in args.skip:
        for i, t in enumerate(times):
            for name, key in (('1-4', 'low'), (f'{n + 1}-{npl}', 'high')):
                a, b = live[key][i], off[key][i]
                print(f'| (b) E modes {name} at {t:g} s (J) | {a:.3g} | {b:.3g} | '
                      f'{a / b if b else float("nan"):.3g} |')
    print()
    for key in ('open_facts', 'closed_facts', 'free_facts'):
        if key in live:
            print(f'{key}: {live[key]}')
    print(f'load at end {_load()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
