"""
The model commands: ``modes``, ``simulate``, ``spillover``, ``decay``, ``tune``, ``noise``.

Each ``cmd_*`` takes the parsed arguments and returns the exit status;
`add_parsers` adds their parser entries (docs/cli.md).
"""

import csv
import json
import os
import sys

from beam_observer.cli.common import (
    add_common, config_values, DtArg, Progress, settings)
from beam_observer.config.settings import Settings
from beam_observer.core.checks import check_system
from beam_observer.core.errors import ParameterError, translated
from beam_observer.core.paper import PAPER_GAINS, PAPER_GAMMA, paper_initial_error, PAPER_MODES
from beam_observer.studies.analysis import paper_experiment
from beam_observer.studies.atlas import slowest_eigenvalue
from beam_observer.studies.figures import plot_simulation, plot_spillover, plot_tune
import numpy as np
import yaml


# -- modes -----------------------------------------------------------------
def cmd_modes(args):
    """Print omega_j, B1, C1 and the check report."""
    st = settings(args, modes=args.modes)
    system = st.system()
    report = check_system(system, st.gains, 1.0 / st['observer.rate'])
    if args.json:
        json.dump({'omega': system.omega.tolist(),
                   'frequency_hz': (system.omega / (2 * np.pi)).tolist(),
                   'B1': system.b1.tolist(), 'C1': system.c1.tolist(),
                   'output_model': system.output_model,
                   'outputs': list(system.output_names), 'inputs': list(system.input_names),
                   'checks': report.as_dicts()}, sys.stdout, indent=1)
        print()
        return 0
    print(f'{system.n_modes} modes, output_model = {system.output_model}')
    print(f'{"j":>4} {"omega (rad/s)":>16} {"f (Hz)":>12}   '
          + ' '.join(f'{n:>13}' for n in system.input_names) + '   '
          + ' '.join(f'{n:>17}' for n in system.output_names))
    for j in range(system.n_modes):
        print(f'{j + 1:4d} {system.omega[j]:16.8g} {system.omega[j] / (2 * np.pi):12.6g}   '
              + ' '.join(f'{v:13.5g}' for v in system.b1[j]) + '   '
              + ' '.join(f'{v:17.5g}' for v in system.c1[:, j]))
    print('B1 columns: body_force per N (kg^-1/2), piezo per N m (kg^-1/2 m^-1); '
          'C1 rows per unit xi_j, see docs/derivation.md.')
    print(report.to_text())
    return 0


# -- simulate --------------------------------------------------------------
def cmd_simulate(args):
    """Run the paper's experiment: ||e_N(t)||^2 for each gain (--plant-modes: a richer plant)."""
    if args.plant_modes is not None or args.plant:
        return cmd_simulate_plant(args)
    if args.plant_model or args.plant_set or args.output_model or args.seed is not None:
        raise ParameterError('--plant-model/--plant-set/--output-model/--seed', '...',
                             "only with --plant or --plant-modes (without them: the paper's "
                             'experiment)')
    st = settings(args, modes=args.modes)
    if args.dt <= 0 or args.t_end <= 0:
        raise ParameterError('--dt/--t-end', [args.dt, args.t_end], 'positive seconds')
    for g in args.gains:
        if not (np.isfinite(g) and g > 0):
            raise ParameterError('--gains', args.gains, 'every gain > 0')
    system = st.system()
    n_steps = int(round(args.t_end / args.dt))
    t = np.arange(n_steps + 1) * args.dt
    results = {}
    for g in args.gains:
        norm, e = paper_experiment(
            system, g, args.method, args.dt, n_steps, st.input_signal(),
            Progress(f'N={system.n_modes} gamma={g:g} {args.method}', args.quiet))
        results[g] = (norm, e)
        print(f'gamma = {g:g}: ||e(0)||^2 = {norm[0]:.6e}, ||e({t[-1]:g} s)||^2 = {norm[-1]:.6e}'
              f' (ratio {norm[-1] / norm[0]:.3e})')
    if args.csv:
        with open(args.csv, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['gamma', 't', 'e_norm_sq'])
            for g, (norm, _) in results.items():
                for tk, nk in zip(t, norm):
                    w.writerow([f'{g:g}', f'{tk:.9g}', f'{nk:.17g}'])
        print(f'wrote {args.csv}')
    if args.plot:
        plot_simulation(args.plot, t, results, system, args.method)
        print(f'wrote {args.plot}')
    return 0


def _plant_set(items):
    """``--plant-set beam.KEY=VALUE`` (repeatable) as ``plant.beam.KEY`` overrides."""
    out = {}
    for item in items or ():
        key, sep, text = item.partition('=')
        key = key.strip()
        if key.startswith('plant.'):
            key = key[len('plant.'):]
        if not sep or not key.startswith('beam.'):
            raise ParameterError('--plant-set', item, 'beam.KEY=VALUE, e.g. '
                                 'beam.bending_stiffness=38.0')
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ParameterError('--plant-set', item, 'a number or a list [a, b, ...]') from None
        out[f'plant.{key}'] = value
    return out


def _spillover_settings(args, n_plant, modes, output_model=None, plant_model=None,
                        plant_set=()):
    """Return the checked settings of a run with a richer plant (refusals name the parameter)."""
    values = config_values(args)
    values['modes'] = modes
    if n_plant is not None:              # None: plant.modes of the file
        values['plant.modes'] = n_plant
    if output_model:
        values['output_model'] = output_model
    if plant_model:
        values['plant.model'] = plant_model
    values.update(_plant_set(plant_set))
    st = Settings(values)
    st.check_plant()
    return st


def _check_run(args):
    """Refuse ``--dt``/``--t-end`` that are not positive seconds and ``--gains`` not all > 0."""
    if not (np.isfinite(args.dt) and args.dt > 0 and np.isfinite(args.t_end)
            and args.t_end > 0):
        raise ParameterError('--dt/--t-end', [args.dt, args.t_end], 'positive seconds')
    for g in args.gains:
        if not (np.isfinite(g) and g > 0):
            raise ParameterError('--gains', args.gains, 'every gain > 0')


def cmd_simulate_plant(args):
    """
    Run the plant of --config (or of --plant-modes modes) and the observer side by side.

    Every ``plant.*`` key of the file counts, as in ``plant_node`` and
    ``synthesize``: ``plant.beam.*``, ``plant.model``, ``plant.modes`` (unless
    --plant-modes), ``plant.damping_ratio``, ``plant.initial_condition``, the
    input ``plant.input.*`` clipped to ``plant.input_limits``, the noise
    ``plant.noise.*`` (--seed replaces the seed) and ``plant.rate`` (the step,
    unless --dt); the observer's model takes ``beam.damping_ratio``.
    """
    from beam_observer.config.settings import input_limits
    from beam_observer.core.observer import Observer
    from beam_observer.core.projection import build_plant
    from beam_observer.recorded.synthesize import check_seed
    from beam_observer.studies.spillover import simulate_spillover
    if args.method not in ('sampled', 'zoh'):
        raise ParameterError('--method', args.method,
                             'sampled or zoh with --plant or --plant-modes')
    st = _spillover_settings(args, args.plant_modes, args.modes, args.output_model,
                             args.plant_model, args.plant_set)
    if not isinstance(args.dt, DtArg):             # no --dt: the plant's own step
        args.dt = 1.0 / st['plant.rate']
    _check_run(args)
    seed = check_seed(args.seed)
    n_plant = st['plant.modes']
    n_steps = int(round(args.t_end / args.dt))
    signals = [st.input_signal()]
    limits = input_limits(st)
    rows = {}
    for g in args.gains:
        setup = build_plant(st, args.dt, st['plant.initial_condition'], noise=True, seed=seed)
        system = setup.observer_system.truncated(args.modes)
        obs = Observer(system, [g] * system.n_outputs, args.dt, args.method,
                       damping_ratio=st['beam.damping_ratio'])
        label = (f'N={args.modes} gamma={g:g} {args.method} plant {st["plant.model"]} '
                 f'{n_plant}')
        t, e2, s2, dw = simulate_spillover(setup, obs, n_steps, signals,
                                           progress=Progress(label, args.quiet), limits=limits)
        rows[g] = (t, e2, s2, dw)
        print(f'gamma = {g:g}: ||e_N(0)||^2 = {e2[0]:.6e}, at {t[-1]:g} s: ||e_N||^2 = '
              f'{e2[-1]:.6e}, state_error_sq = {s2[-1]:.6e}, deflection_error = '
              f'{dw[-1]:.3e} m')
    sigma = st['plant.noise.sigma']
    print(f'plant {st["plant.model"]} {n_plant} modes, damping ratio '
          f'{st["plant.damping_ratio"]:g} (model {st["beam.damping_ratio"]:g}), input '
          f'{st["plant.input.kind"]}, initial condition {st["plant.initial_condition"]}, '
          + (f'noise sigma {sigma} seed {st["plant.noise.seed"] if seed is None else seed}'
             if any(s > 0 for s in sigma) else 'no noise')
          + f', h = {args.dt:g} s')
    if args.csv:
        with open(args.csv, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['gamma', 't', 'e_norm_sq', 'state_error_sq', 'deflection_error'])
            for g, (t, e2, s2, dw) in rows.items():
                for row in zip(t, e2, s2, dw):
                    w.writerow([f'{g:g}', f'{row[0]:.9g}'] + [f'{v:.17g}' for v in row[1:]])
        print(f'wrote {args.csv}')
    if args.plot:
        system = st.system()
        plot_simulation(args.plot, rows[args.gains[0]][0],
                        {g: (r[1], None) for g, r in rows.items()}, system,
                        f'{args.method}, plant {st["plant.model"]} {n_plant} modes')
        print(f'wrote {args.plot}')
    return 0


# -- spillover ---------------------------------------------------------------
def cmd_spillover(args):
    """Print the steady floors of the three error measures per (N, gamma), input and case."""
    from beam_observer.studies.spillover import SENSITIVITY_CASES, spillover_study
    _check_run(args)
    if min(args.modes) < 1:
        raise ParameterError('--modes', args.modes, 'integers >= 1')
    st = _spillover_settings(args, args.plant_modes, max(args.modes), args.output_model,
                             args.plant_model, args.plant_set)
    cases = ('nominal',) if args.no_sensitivity else SENSITIVITY_CASES
    progress = Progress(f'spillover plant {st["plant.model"]} {args.plant_modes}', args.quiet)
    rows = spillover_study(st, args.modes, args.gains, args.dt, args.t_end, tuple(args.input),
                           cases, (args.input[0],), args.method,
                           progress=lambda f, _label: progress(f))
    print(f'Spillover floors (median over the last third of {args.t_end:g} s; last/mid: '
          'that over the median of the middle third, outside 0.5..2: not settled): plant '
          f'{st["plant.model"]} {args.plant_modes} modes, observer {args.method} h = '
          f'{args.dt:g} s, output_model {st["output_model"]}, paper start on every plant mode')
    print(f'{"input":>6} {"case":>16} {"N":>4} {"gamma":>7} {"||e_N||^2":>11} '
          f'{"state_err^2":>11} {"beyond N":>9} {"defl. (m)":>10} {"last/mid":>8}')
    for r in rows:
        beyond = 1 - r['e_norm_sq'] / r['state_error_sq'] if r['state_error_sq'] > 0 else 0.0
        print(f'{r["input"]:>6} {r["case"]:>16} {r["modes"]:4d} {r["gamma"]:7g} '
              f'{r["e_norm_sq"]:11.3e} {r["state_error_sq"]:11.3e} {beyond:9.1%} '
              f'{r["deflection_error"]:10.3e} {r["settling"]:8.2f}'
              + ('  still falling' if r['settling'] < 0.5 else
                 '  still rising' if r['settling'] > 2.0 else ''))
    if args.csv:
        with open(args.csv, 'w', newline='') as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        print(f'wrote {args.csv}')
    if args.plot:
        plot_spillover(args.plot, rows, st)
        print(f'wrote {args.plot}')
    return 0


# -- decay -----------------------------------------------------------------
def cmd_decay(args):
    """Decay rate of ||e|| for every (N, gamma); ``--atlas`` for the N x gamma atlas."""
    st = settings(args)
    if args.atlas:
        return cmd_atlas(args, st)
    if args.modes is None or args.gains is None:
        raise ParameterError('--modes/--gains', None, 'both given (or --atlas)')
    if args.method == 'sampled' and not args.dt > 0:
        raise ParameterError('--dt', args.dt, 'a step > 0 s')
    for g in args.gains:
        if not (np.isfinite(g) and g > 0):
            raise ParameterError('--gains', args.gains, 'every gain > 0')
    full = st.system(max(args.modes))
    rows = []
    for n in args.modes:
        system = full.truncated(n)
        for g in args.gains:
            gains = [g] * system.n_outputs
            d = slowest_eigenvalue(system, gains, args.method,
                                   args.dt if args.method == 'sampled' else None)
            if not d.refined:
                print(f'beam-observer: warning: N = {n}, gamma = {g:g}: Newton did not '
                      f'converge on the secular determinant; the rate {d.rate:.3g} is only '
                      f'the dense estimate', file=sys.stderr)
            rows.append({'modes': n, 'gamma': g, 'method': args.method,
                         'dt': args.dt if args.method == 'sampled' else None,
                         'rate': d.rate, 'rate_e_norm_sq': 2 * d.rate,
                         'slowest_mode': d.slowest_mode, 'refined': d.refined,
                         'eigenvalue': [d.eigenvalue.real, d.eigenvalue.imag]})
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
        return 0
    label = 'exact (continuous)' if args.method == 'exact' else f'sampled, h = {args.dt:g} s'
    print(f'Decay rate sigma of ||e|| (||e||^2 ~ exp(-2 sigma t)), {label}')
    print(f'{"N":>4} {"gamma":>7} {"sigma (1/s)":>13} {"slowest mode":>13} {"eigenvalue":>28}')
    for r in rows:
        ev = complex(*r['eigenvalue'])
        print(f'{r["modes"]:4d} {r["gamma"]:7g} {r["rate"]:13.6g} {r["slowest_mode"]:13d} '
              f'{ev.real:13.6g}{ev.imag:+13.6g}j')
    return 0


def cmd_atlas(args, st):
    """Decay-rate atlas: N = 1..N_max x gamma grid, both methods and output models."""
    from beam_observer.studies.figures import plot_atlas, plot_atlas_fit
    from beam_observer.studies.atlas import decay_atlas, fit_power_law, log_grid
    if args.modes_max < 1:
        raise ParameterError('--modes-max', args.modes_max, 'an integer >= 1')
    dt = float(args.dt) if isinstance(args.dt, DtArg) else 1.0 / st['observer.rate']
    if not (np.isfinite(dt) and dt > 0):
        raise ParameterError('--dt', dt, 'a step > 0 s')
    with translated({'spec': '--gains-grid'}):
        gammas = log_grid(args.gains_grid)
    modes = range(1, args.modes_max + 1)
    with translated({'modes': '--modes-max'}):
        atlas = decay_atlas(st.beam, modes, gammas, dt, tuple(args.output_models),
                            progress=Progress(f'atlas N=1..{args.modes_max} x {gammas.size} '
                                              'gains', args.quiet))
    fits = {}
    for a, model in enumerate(atlas.output_models):
        for b, method in enumerate(atlas.methods):
            for k, g in enumerate(atlas.gammas):
                fits[(model, method, float(g))] = fit_power_law(atlas.modes,
                                                                atlas.rate[a, b, :, k])
    atlas.fits = fits
    print(f'Decay-rate atlas: N = 1..{args.modes_max}, {gammas.size} gains, sampled h = {dt:g} s,'
          f' {atlas.seconds:.1f} s; Newton-polished {atlas.refined.mean():.1%} of points')
    print(f'{"model":>9} {"method":>8} {"gamma":>8} {"exponent":>9} {"+-":>6} '
          f'{"range N":>11} {"max factor":>10}   local slopes [N, 2N]')
    for (model, method, g), f in fits.items():
        local = ' '.join(f'{s:+.2f}' for _, _, s in f.local[-4:])
        print(f'{model:>9} {method:>8} {g:8.3g} {f.exponent:9.3f} {f.stderr:6.3f} '
              f'{f.n_lo:>5d}-{f.n_hi:<5d} {f.max_factor:10.2f}   {local}')
    with open(args.csv, 'w', newline='') as fh:
        rows = list(atlas.rows())
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    fit_csv = os.path.splitext(args.csv)[0] + '_fits.csv'
    with open(fit_csv, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['output_model', 'method', 'gamma', 'exponent', 'stderr', 'prefactor',
                    'n_lo', 'n_hi', 'max_factor', 'points'])
        for (model, method, g), f in fits.items():
            w.writerow([model, method, f'{g:.6g}', f'{f.exponent:.6g}', f'{f.stderr:.3g}',
                        f'{f.prefactor:.6g}', f.n_lo, f.n_hi, f'{f.max_factor:.4g}', f.points])
    plot_atlas(args.plot, atlas)
    plot_atlas_fit(args.fit_plot, atlas, fits)
    print(f'wrote {args.csv}, {fit_csv}, {args.plot}, {args.fit_plot}')
    return 0


# -- tune --------------------------------------------------------------------
def cmd_tune(args):
    """Per-output gains that maximise the decay rate; print and write a YAML snippet."""
    from beam_observer.studies.design import tune_gains, yaml_snippet
    st = settings(args, modes=args.modes)
    dt = None
    if args.method == 'sampled':
        dt = float(args.dt) if isinstance(args.dt, DtArg) else 1.0 / st['observer.rate']
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError('--dt', dt, 'a step > 0 s')
    if args.starts < 1:
        raise ParameterError('--starts', args.starts, 'an integer >= 1')
    system = st.system()
    result = tune_gains(system, args.method, dt, starts=args.starts, seed=args.seed,
                        progress=Progress(f'tune N={system.n_modes} {args.method}', args.quiet))
    how = 'continuous error' if args.method == 'exact' else f'sampled, h = {dt:g} s'
    print(f'Gain design, N = {system.n_modes}, output_model = {system.output_model}, {how}, '
          f'{result.evaluations} rate evaluations')
    print(f'{"output":>20} {"gamma_s":>14}')
    for name, g in zip(system.output_names, result.gains):
        print(f'{name:>20} {g:14.8g}')
    print(f'decay rate of ||e||: tuned {result.rate:.6g} 1/s (limiting mode '
          f'{result.slowest_mode})')
    print(f'                     best uniform gamma = {result.uniform_gamma:.6g}: '
          f'{result.uniform_rate:.6g} 1/s (x{result.rate / result.uniform_rate:.3g})')
    print(f'                     gamma = {PAPER_GAMMA:g}: {result.paper_rate:.6g} 1/s '
          f'(x{result.rate / result.paper_rate:.3g})')
    print('starts (rate, 1/s): ' + ', '.join(f'{v:.4g}' for _, v in result.starts))
    if args.plot:
        plot_tune(args.plot, st, system, args.method, dt, result)
        print(f'wrote {args.plot}')
    snippet = yaml_snippet(result, system, args.method, dt)
    print(snippet, end='')
    with open(args.output, 'w', encoding='utf-8') as fh:
        fh.write(snippet)
    print(f'wrote {args.output}')
    return 0


# -- noise -------------------------------------------------------------------
def cmd_noise(args):
    """Luenberger (gamma = 6, best uniform, tuned) against the Kalman filter under noise."""
    from beam_observer.studies.figures import plot_noise
    from beam_observer.studies.design import tune_gains
    from beam_observer.core.kalman import KalmanObserver, noise_parameters
    from beam_observer.studies.noise_study import compare, luenberger
    st = settings(args)
    dt = 1.0 / st['observer.rate']
    full = st.system(max(args.modes))
    sv, sw = noise_parameters(args.sigma, args.process_sigma, full.n_outputs)
    n_steps, burn_in = int(round(args.t_end / dt)), int(round(args.burn_in / dt))
    if not 0 <= burn_in < n_steps:
        raise ParameterError('--burn-in', args.burn_in, '0 <= burn-in < --t-end')
    record = max(1, n_steps // 2000)
    studies, rows = {}, []
    for n in args.modes:
        system = full.truncated(n)
        tuned = tune_gains(system, 'sampled', dt, starts=args.starts)
        paper = luenberger(system, [PAPER_GAMMA] * system.n_outputs, dt)
        obs = {f'luenberger gamma={PAPER_GAMMA:g}': paper,
               f'luenberger uniform {tuned.uniform_gamma:.3g}':
                   luenberger(system, [tuned.uniform_gamma] * system.n_outputs, dt),
               'luenberger tuned': luenberger(system, tuned.gains, dt),
               'kalman': KalmanObserver(system, dt, sv, sw)}
        res = compare(system, dt, obs, sv, sw, n_steps, burn_in, paper_initial_error(system),
                      seed=args.seed, record_every=record,
                      progress=Progress(f'noise N={n}', args.quiet))
        studies[n] = res
        print(f'N = {n}: sigma_v = {sv.tolist()}, sigma_w = {sw:g} N, h = {dt:g} s, '
              f'{args.t_end:g} s ({args.burn_in:g} s burn-in); tuned gains '
              + ', '.join(f'{g:.4g}' for g in tuned.gains))
        print(f'  {"observer":<28} {"RMS measured":>13} {"RMS theory":>11} {"+-(ms)":>9} '
              f'{"settle (s)":>10} {"rate (1/s)":>10}')
        for r in res:
            print(f'  {r.name:<28} {r.measured_rms:13.4e} {r.theory_rms:11.4e} '
                  f'{r.theory_std / r.theory_ms:8.1%} {r.settling:10.4g} {r.rate:10.4g}')
            rows.append([n, r.name, r.measured_rms, r.theory_rms, r.theory_std, r.theory_ms,
                         r.settling, r.rate])
    if args.csv:
        with open(args.csv, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['modes', 'observer', 'rms_measured', 'rms_theory', 'ms_std',
                        'ms_theory', 'settling_s', 'rate'])
            w.writerows(rows)
        print(f'wrote {args.csv}')
    if args.plot:
        plot_noise(args.plot, studies, dt, record)
        print(f'wrote {args.plot}')
    return 0


def add_parsers(sub):
    """Add the parser entries of modes, simulate, spillover, decay, tune and noise."""
    p = sub.add_parser('modes', help='frequencies, B1, C1 and the assumption checks')
    add_common(p)
    p.add_argument('--modes', type=int, help='N (default: from the config)')
    p.add_argument('--json', action='store_true', help='machine-readable output')
    p.set_defaults(func=cmd_modes)

    p = sub.add_parser('simulate', help="the paper's experiment: ||e_N(t)||^2")
    add_common(p)
    p.add_argument('--modes', type=int, required=True, help='N')
    p.add_argument('--gains', type=float, nargs='+', required=True,
                   help='one run per value; each applies to every output')
    p.add_argument('--t-end', type=float, required=True, help='s')
    p.add_argument('--method', choices=('exact', 'sampled', 'zoh'), default='exact')
    p.add_argument('--dt', type=DtArg, default=1e-3,
                   help='output grid / sample step (s); with --plant or --plant-modes '
                   'default 1 / plant.rate')
    p.add_argument('--csv', help='write gamma,t,e_norm_sq (long form; with --plant or '
                   '--plant-modes also state_error_sq,deflection_error)')
    p.add_argument('--plot', help='write a PNG')
    g = p.add_argument_group('the plant of --config beside the observer (sampled and zoh): '
                             'every plant.* key of the file (beam, model, modes, damping, '
                             'noise, input, limits, initial condition, rate)')
    g.add_argument('--plant', action='store_true',
                   help="simulate the file's plant (plant.modes from the file; without "
                   "--plant and --plant-modes: the paper's truncated experiment)")
    g.add_argument('--plant-modes', type=int, help='plant.modes: the plant simulates NP >= N '
                   'modes (implies --plant)')
    g.add_argument('--seed', type=int, help="plant.noise.seed instead of the file's")
    g.add_argument('--plant-model', choices=('modal', 'fem'), help='plant.model')
    g.add_argument('--plant-set', action='append', metavar='beam.KEY=VALUE',
                   help='plant.beam.KEY override, repeatable (beam.bending_stiffness=38.0)')
    g.add_argument('--output-model', choices=('paper', 'physical'),
                   help='output_model (fem needs physical)')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('spillover', help='error floors of an observer on a richer plant')
    add_common(p)
    p.add_argument('--modes', type=int, nargs='+', default=[6, 16, 40], help='N values')
    p.add_argument('--plant-modes', type=int, default=200, help='plant.modes (>= every N)')
    p.add_argument('--gains', type=float, nargs='+', default=[0.8, 6.0, 12.0],
                   help='uniform gamma values')
    p.add_argument('--input', nargs='+', choices=('sine', 'chirp'), default=['sine', 'chirp'],
                   help='plant input: plant.input.frequency sine, 2-50 Hz chirp (the first '
                   'one is used for the parameter-error cases)')
    p.add_argument('--t-end', type=float, default=10.0, help='run length (s)')
    p.add_argument('--dt', type=float, default=1e-3, help='sample step (s)')
    p.add_argument('--method', choices=('sampled', 'zoh'), default='sampled')
    p.add_argument('--plant-model', choices=('modal', 'fem'), help='plant.model')
    p.add_argument('--plant-set', action='append', metavar='beam.KEY=VALUE',
                   help='plant.beam.KEY override, repeatable')
    p.add_argument('--output-model', choices=('paper', 'physical'), help='output_model')
    p.add_argument('--no-sensitivity', action='store_true',
                   help='skip the parameter-error cases (EI +-2 %%, body mass +-10 %%, '
                   'sensor 1 5 mm off)')
    p.add_argument('--csv', help='write the table')
    p.add_argument('--plot', help='write a PNG')
    p.set_defaults(func=cmd_spillover)

    p = sub.add_parser('decay', help='decay rate of ||e|| for every (N, gamma)')
    add_common(p)
    p.add_argument('--modes', type=int, nargs='+', help='N values (required without --atlas)')
    p.add_argument('--gains', type=float, nargs='+',
                   help='gamma values (required without --atlas)')
    p.add_argument('--method', choices=('exact', 'sampled'), default='exact')
    p.add_argument('--dt', type=DtArg, default=1e-3,
                   help='sample step for sampled (s); --atlas: default 1 / observer.rate')
    p.add_argument('--json', action='store_true')
    g = p.add_argument_group('atlas (both methods, N = 1..N_max)')
    g.add_argument('--atlas', action='store_true', help='compute the N x gamma atlas')
    g.add_argument('--modes-max', type=int, default=200, help='N_max (default 200)')
    g.add_argument('--gains-grid', default=','.join(['0.1:100:10', *map(str, PAPER_GAINS)]),
                   help='LO:HI:COUNT (log grid) and/or numbers, comma separated')
    g.add_argument('--output-models', nargs='+', choices=('paper', 'physical'),
                   default=['paper', 'physical'])
    g.add_argument('--csv', default='decay_atlas.csv',
                   help='long-form CSV (fits go to <name>_fits.csv)')
    g.add_argument('--plot', default='decay_atlas.png', help='heat-map PNG')
    g.add_argument('--fit-plot', default='decay_atlas_fit.png', help='log-log fit PNG')
    p.set_defaults(func=cmd_decay)

    p = sub.add_parser('tune', help='per-output gains that maximise the decay rate')
    add_common(p)
    p.add_argument('--modes', type=int, required=True, help='N')
    p.add_argument('--method', choices=('exact', 'sampled'), default='exact')
    p.add_argument('--dt', type=DtArg, default=1e-3,
                   help='sample step for sampled (s); default 1 / observer.rate')
    p.add_argument('--starts', type=int, default=8, help='optimiser starts (default 8)')
    p.add_argument('--seed', type=int, default=0, help='seed of the random starts')
    p.add_argument('--output', default='tuned_gains.yaml', help='YAML snippet to write')
    p.add_argument('--plot', help='PNG: rate against uniform gamma, tuned rate marked')
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser('noise', help='Luenberger vs Kalman filter under measurement noise')
    add_common(p)
    p.add_argument('--modes', type=int, nargs='+', default=list(PAPER_MODES),
                   help='N values')
    p.add_argument('--sigma', type=float, nargs='+', required=True,
                   help='measurement noise per output (one value: all outputs)')
    p.add_argument('--process-sigma', type=float, default=0.1,
                   help='random body force (N) in the plant and the filter')
    p.add_argument('--t-end', type=float, default=60.0, help='run length (s)')
    p.add_argument('--burn-in', type=float, default=20.0, help='discarded start (s)')
    p.add_argument('--starts', type=int, default=4, help='starts of the gain tuning')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--csv', help='write the table')
    p.add_argument('--plot', help='write a PNG')
    p.set_defaults(func=cmd_noise)
