"""The ``control`` command: the LQR on the observer's model and its closed-loop check."""

import sys

from beam_observer.cli.common import add_common, settings
from beam_observer.core.errors import ParameterError
import numpy as np

# ControlDesignError names the model's arguments; the CLI says which flag that is.
_CONTROL_FLAGS = (('mode_weights', '--mode-weights'), ('input_weights', '--input-weights'),
                  ('damping_ratio', '--damping-ratio'), ('gains', '--gains'),
                  ('dt', '--dt'))


def cmd_control(args):
    """Design the LQR on N modes and print the closed-loop check against NP plant modes."""
    from beam_observer.core.control import (
        closed_loop_check, ControlDesignError, DEFAULT_MODE_WEIGHTS, default_input_weights,
        design_lqr)
    from beam_observer.config.settings import input_limits
    if args.modes < 1 or args.plant_modes < args.modes:
        raise ParameterError('--modes/--plant-modes', [args.modes, args.plant_modes],
                             '1 <= N <= NP')
    st = settings(args, **{'modes': args.modes})
    dt = args.dt if args.dt is not None else 1.0 / st['observer.rate']
    gains = args.gains if args.gains is not None else list(st.gains)
    if len(gains) == 1:
        gains = gains * st.n_outputs
    mw = args.mode_weights if args.mode_weights is not None else list(DEFAULT_MODE_WEIGHTS)
    iw = args.input_weights if args.input_weights is not None else \
        default_input_weights(st.n_inputs, input_limits(st).tolist())
    try:
        if args.study:
            return _control_study(args, st, mw, iw)
        observer_system = st.system(args.modes)
        plant_system = st.plant_system(args.plant_modes)
        k = design_lqr(observer_system, dt, mw, iw)
        report = closed_loop_check(observer_system, plant_system, gains, k, dt,
                                   damping_ratio=args.damping_ratio, delay=args.delay)
    except ControlDesignError as err:
        text = str(err)
        for name, flag in _CONTROL_FLAGS:
            if text.startswith(name):
                text = flag + text[len(name):]
                break
        print(f'beam-observer: error: {text}', file=sys.stderr)
        return 2
    print(f'LQR: mode weights {np.array2string(np.asarray(mw, float), precision=4)} (1/J), '
          f'input weights {np.array2string(np.asarray(iw, float), precision=4)}; '
          f'|K| per input {np.array2string(np.abs(k).max(axis=1), precision=4)}')
    print(report.summary(table=not args.brief))
    return 0


def _control_study(args, st, mw, iw):
    """``--study``: the energy-decay and disturbance table (docs/control.md)."""
    from beam_observer.core.control import minimum_damping
    from beam_observer.studies.control_study import (
        control_study, plot_control_study, study_table)
    if args.dt is not None or args.gains is not None:
        raise ParameterError('--study', '--dt/--gains', 'observer.rate and observer.gains '
                             'from the config (the study runs the loop at them)')
    modes = sorted({*args.study_modes, args.modes})
    rows = control_study(st, modes, args.plant_modes, mw, iw, args.damping_ratio)
    for r in rows:
        if r['growing']:
            r['zeta_min'] = minimum_damping(st.system(r['modes']),
                                            st.plant_system(args.plant_modes), st.gains,
                                            r['K'], r['dt'], steps=8)
    print(f'plant {args.plant_modes} modes, zeta = {args.damping_ratio:g}, observer '
          f'{st["observer.method"]} at {st["observer.rate"]:g} Hz, gains {st.gains.tolist()}; '
          f'free vibration from the paper start; sine: {st["plant.input.amplitude"]:g} on '
          f'input {st["plant.input.channel"]} at {st["plant.input.frequency"]:g} Hz')
    print('\n'.join(study_table(rows)))
    if args.plot:
        plot_control_study(args.plot, rows, f'LQR on the observer, {args.plant_modes}-mode '
                           f'plant, zeta = {args.damping_ratio:g}')
        print(f'wrote {args.plot}')
    if args.long_plot:
        from beam_observer.studies.control_study import plot_long_run
        runs = plot_long_run(args.long_plot, st, args.modes, args.plant_modes,
                             (0.0, args.damping_ratio or 0.002), 60.0, mw, iw)
        for zeta, run in runs.items():
            print(f'60 s, N = {args.modes}, zeta = {zeta:g}: modes 1-4 {run["low"][0]:.3g} -> '
                  f'{run["low"][-1]:.3g} J, modes > N {run["high"][0]:.3g} -> '
                  f'{run["high"][-1]:.3g} J')
        print(f'wrote {args.long_plot}')
    return 0


def add_parser(sub):
    """Add the parser entry of control."""
    p = sub.add_parser('control', help='LQR on the observer model and the closed-loop '
                       'spillover check')
    add_common(p)
    p.add_argument('--modes', type=int, required=True, help='N (observer and design)')
    p.add_argument('--plant-modes', type=int, default=100, help='NP >= N (default 100)')
    p.add_argument('--gains', type=float, nargs='+',
                   help='observer gamma_s (one value: every output; default observer.gains)')
    p.add_argument('--dt', type=float, help='sample period (s; default 1 / observer.rate)')
    p.add_argument('--mode-weights', type=float, nargs='+',
                   help='weights on the modal energies (1/J): one value for every mode, or '
                   'the first modes (the rest 0); default 10 10 10 10')
    p.add_argument('--input-weights', type=float, nargs='+',
                   help='weights on the inputs (1/N^2, 1/(N m)^2); default Bryson at the '
                   'limits, patches x 1e4')
    p.add_argument('--damping-ratio', type=float, default=0.0,
                   help='plant modal damping ratio zeta (default 0: lossless)')
    p.add_argument('--delay', type=int, choices=range(0, 21), default=1, metavar='D',
                   help='samples between estimate and applied command, 0 .. 20 (1: the ROS '
                   'loop; controller.max_delay: the longest it accepts)')
    p.add_argument('--brief', action='store_true', help='no per-mode table')
    p.add_argument('--study', action='store_true',
                   help='the energy-decay table: free vibration and the plant.input sine, '
                   'open vs closed, for --study-modes and --modes')
    p.add_argument('--study-modes', type=int, nargs='+', default=[6, 16, 40],
                   help='N values of --study')
    p.add_argument('--plot', help='--study: write a PNG')
    p.add_argument('--long-plot', help='--study: also a 60 s free run at --modes, lossless '
                   'and damped (--damping-ratio, else 0.002), energies of modes 1-4 and > N')
    p.set_defaults(func=cmd_control)
