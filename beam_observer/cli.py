"""
Command line: ``beam-observer modes | simulate | decay | tune | noise | spillover | control``.

Recorded data: ``beam-observer replay | record | play | synthesize`` (rosbag2 bags),
``beam-observer identify`` (the beam's parameters from a recording).

Reads the same ROS 2 parameter file as the nodes (``config/beam.yaml``: the
``/**`` block, then an ``observer_node`` block if any); flags override it.
Errors in the configuration print one line and exit with status 2.
"""

import argparse
import csv
import json
import os
import sys
import time

from beam_observer.config.options import check_cli
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.checks import check_system
from beam_observer.core.errors import ParameterError, translated
from beam_observer.core.paper import PAPER_GAINS, PAPER_GAMMA, paper_initial_error, PAPER_MODES
from beam_observer.studies.analysis import paper_experiment
from beam_observer.studies.atlas import slowest_eigenvalue
from beam_observer.studies.figures import (
    plot_replay, plot_simulation, plot_spillover, plot_tune)
import numpy as np
import yaml

# The model's argument names as the flags that set them (`main`; a command whose
# flag differs translates first, e.g. ``modes`` of the atlas as ``--modes-max``).
MODEL_FLAGS = {'dt': '--dt', 'gains': '--gains', 'method': '--method', 'methods': '--method',
               'spec': '--gains-grid', 'modes': '--modes', 'n_modes': '--modes'}
DEFAULT_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                              'config', 'beam.yaml')


def _default_config():
    """``config/beam.yaml`` of a source checkout, else of the installed share dir."""
    if os.path.exists(DEFAULT_CONFIG):
        return DEFAULT_CONFIG
    share = os.path.join(sys.prefix, 'share', 'beam_observer', 'config', 'beam.yaml')
    return share if os.path.exists(share) else None


def _config_values(args):
    """Return the values of ``--config`` (else config/beam.yaml), each ``--params-file`` on top."""
    path = args.config or _default_config()
    values = load_parameter_file(path) if path else {}
    for extra in getattr(args, 'params_file', None) or ():
        values.update(load_parameter_file(extra))
    return values


def _settings(args, **overrides):
    values = _config_values(args)
    for name, value in overrides.items():
        if value is not None:
            values[name] = value
    return Settings(values)


class Progress:
    """Progress lines on stderr for long runs (``label: 45%  3.2 s``)."""

    def __init__(self, label, quiet=False):
        self.label, self.quiet, self.start, self.last = label, quiet, time.monotonic(), -1

    def __call__(self, fraction):
        pct = int(100 * fraction)
        if self.quiet or pct // 10 == self.last // 10 and pct != 100:
            return
        self.last = pct
        print(f'{self.label}: {pct:3d}%  {time.monotonic() - self.start:6.1f} s',
              file=sys.stderr, flush=True)


# -- modes -----------------------------------------------------------------
def cmd_modes(args):
    """Print omega_j, B1, C1 and the check report."""
    st = _settings(args, modes=args.modes)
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
    st = _settings(args, modes=args.modes)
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
    values = _config_values(args)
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
    if not isinstance(args.dt, _DtArg):             # no --dt: the plant's own step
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
    st = _settings(args)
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
    dt = float(args.dt) if isinstance(args.dt, _DtArg) else 1.0 / st['observer.rate']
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
    st = _settings(args, modes=args.modes)
    dt = None
    if args.method == 'sampled':
        dt = float(args.dt) if isinstance(args.dt, _DtArg) else 1.0 / st['observer.rate']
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
    st = _settings(args)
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


# -- recorded data: replay, record, play --------------------------------------------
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
            print(f'beam-observer: error: {err.strerror or err}: '
                  f'{err.filename or ""}', file=sys.stderr)
            return 2
    wrapped.__doc__ = func.__doc__
    return wrapped


def _replay_settings(args, gains=None):
    st = _settings(args, **{'modes': args.modes, 'observer.method': args.method})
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
    st = _settings(args)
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


def _bag_parsers(sub, common):
    """Add the parser entries of replay, record, play and synthesize."""
    p = sub.add_parser('replay', help="run the observer node's estimator on a rosbag2 bag")
    common(p)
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
    common(p)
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


# -- control (issue 14) ------------------------------------------------------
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
    st = _settings(args, **{'modes': args.modes})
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


def _control_parser(sub, common):
    p = sub.add_parser('control', help='LQR on the observer model and the closed-loop '
                       'spillover check')
    common(p)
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
    st = Settings(_config_values(args))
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
    ident.write_parameter_file(args.output, res, record, args.config or _default_config())
    print(f'wrote {args.output}', file=sys.stderr if args.json else sys.stdout)
    if args.plot:
        ident.plot_report(args.plot, res, record)
        print(f'wrote {args.plot}', file=sys.stderr if args.json else sys.stdout)
    return 0


def _identify_parser(sub, common):
    from beam_observer.studies.identify import DEFAULT_FREE, FIT_MODES
    p = sub.add_parser('identify', help="the beam's parameters from a recording of its "
                       'inputs and outputs (docs/identify.md)')
    common(p)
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


def build_parser():
    """Build the argparse parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(prog='beam-observer', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)

    def common(p):
        p.add_argument('--config', help='ROS 2 parameter file (default: config/beam.yaml)')
        p.add_argument('--params-file', action='append', metavar='FILE',
                       help='a parameter file on top of --config (repeatable, later wins): '
                       'e.g. the calibrated.yaml of identify')
        p.add_argument('--quiet', action='store_true', help='no progress on stderr')

    p = sub.add_parser('modes', help='frequencies, B1, C1 and the assumption checks')
    common(p)
    p.add_argument('--modes', type=int, help='N (default: from the config)')
    p.add_argument('--json', action='store_true', help='machine-readable output')
    p.set_defaults(func=cmd_modes)

    p = sub.add_parser('simulate', help="the paper's experiment: ||e_N(t)||^2")
    common(p)
    p.add_argument('--modes', type=int, required=True, help='N')
    p.add_argument('--gains', type=float, nargs='+', required=True,
                   help='one run per value; each applies to every output')
    p.add_argument('--t-end', type=float, required=True, help='s')
    p.add_argument('--method', choices=('exact', 'sampled', 'zoh'), default='exact')
    p.add_argument('--dt', type=_DtArg, default=1e-3,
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
    common(p)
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
    common(p)
    p.add_argument('--modes', type=int, nargs='+', help='N values (required without --atlas)')
    p.add_argument('--gains', type=float, nargs='+',
                   help='gamma values (required without --atlas)')
    p.add_argument('--method', choices=('exact', 'sampled'), default='exact')
    p.add_argument('--dt', type=_DtArg, default=1e-3,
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
    common(p)
    p.add_argument('--modes', type=int, required=True, help='N')
    p.add_argument('--method', choices=('exact', 'sampled'), default='exact')
    p.add_argument('--dt', type=_DtArg, default=1e-3,
                   help='sample step for sampled (s); default 1 / observer.rate')
    p.add_argument('--starts', type=int, default=8, help='optimiser starts (default 8)')
    p.add_argument('--seed', type=int, default=0, help='seed of the random starts')
    p.add_argument('--output', default='tuned_gains.yaml', help='YAML snippet to write')
    p.add_argument('--plot', help='PNG: rate against uniform gamma, tuned rate marked')
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser('noise', help='Luenberger vs Kalman filter under measurement noise')
    common(p)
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
    _bag_parsers(sub, common)
    _control_parser(sub, common)
    _identify_parser(sub, common)
    return parser


class _DtArg(float):
    """A float that remembers it was given on the command line (``--dt``)."""


def main(argv=None):
    """Entry point of ``beam-observer`` and ``python -m beam_observer``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_cli(args)                      # hostile options: one line, before any work
        with translated(MODEL_FLAGS):        # what the model names by argument, by flag
            return args.func(args)
    except ParameterError as err:
        print(f'beam-observer: error: {err}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
