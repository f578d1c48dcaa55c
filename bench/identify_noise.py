"""
Issue 21, the noise check: 20 seeds of sensor noise at 1 % of each output's RMS.

The truth is the beam of config/beam.yaml with the issue's offsets (EI +3 %,
rho -2 %, m -8 %, kappa +6 %, zeta 0.002), recorded noise-free for 30 s at
1 kHz under a 1-120 Hz chirp on the body force (10 s sweeps): the exact modal
plant of 100 modes (``--truth modal``) or the finite-element plant
(``--truth fem --elements E``).  For each seed, white Gaussian noise of
``0.01 x RMS`` of each output is added (what ``plant.noise.sigma`` adds,
`MeasurementNoise`), `identify` runs from config/beam.yaml's values, and the
script counts the seeds whose every parameter lies within 3 stated standard
errors of the truth.  Then the observer's floor (N = 16, physical, gamma
100, 2 Hz sine, 10 s on the same truth, `simulate_spillover`) with the true
values and with each seed's calibrated values (``--floors K``: the first K
seeds; 0 for none), on the noise-free plant or, with ``--floor-noise``, on
the plant with the same sensor noise (one fresh realisation, seed
`FLOOR_SEED`, for every model: what the observer meets on the noisy beam).
Prints a markdown table, the command and the times.

    .venv/bin/python bench/identify_noise.py --truth modal [--seeds 20] [--floors 20]
    .venv/bin/python bench/identify_noise.py --truth fem --elements 400
    .venv/bin/python bench/identify_noise.py --truth modal --t-end 30 --floor-noise
"""

import argparse
import os
import sys
import time

from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.modal import build_system
from beam_observer.studies import identify as ident
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLOOR_SEED = 1000          # the noise of the floor runs: a recording none of the fits saw
SYMBOL = {'beam.bending_stiffness': 'EI', 'beam.linear_density': 'rho',
          'beam.body_mass': 'm', 'beam.spring_stiffness': 'kappa',
          'beam.damping_ratio': 'zeta'}


def truth_system(values, truth, elements):
    if truth == 'modal':
        return build_system(ident.true_beam(values), 100, 'physical')
    from beam_observer.core.fem import build_fem_system
    return build_fem_system(ident.true_beam(values), elements)


def observer_floor(values, truth, elements, model, sigma=None):
    """
    Floor of ||e_N||^2 (N = 16, gamma 100, sine) on the truth plant with `model`'s values.

    `sigma`: the plant's sensor noise (``plant.noise.sigma``, one per output,
    seed `FLOOR_SEED`, the same realisation for every model); None: noise-free.
    """
    from beam_observer.core.observer import Observer
    from beam_observer.core.plant import InputSignal
    from beam_observer.core.projection import build_plant
    from beam_observer.studies.spillover import floor, simulate_spillover
    tv = ident.true_values(values)
    plant = {f'plant.{k}': v for k, v in tv.items() if k != 'beam.damping_ratio'}
    base = {**values, **plant, 'modes': 16, 'plant.damping_ratio': ident.TRUTH_DAMPING,
            'plant.model': truth, 'plant.modes': 100}
    if truth == 'fem':
        base['plant.fem.elements'] = elements
    if sigma is not None:
        base['plant.noise.sigma'] = [float(s) for s in sigma]
        base['plant.noise.seed'] = FLOOR_SEED
    st = Settings({**base, **model})
    setup = build_plant(st, 1e-3, noise=sigma is not None)
    obs = Observer(setup.observer_system.truncated(16), [100.0] * 5, 1e-3, 'sampled',
                   damping_ratio=st['beam.damping_ratio'])
    _, e2, _, _ = simulate_spillover(setup, obs, 10000, [InputSignal('sine', 0, 1.0, 2.0)], 10)
    return floor(e2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--truth', choices=('modal', 'fem'), default='modal')
    ap.add_argument('--elements', type=int, default=400)
    ap.add_argument('--seeds', type=int, default=20)
    ap.add_argument('--first', type=int, default=0, help='first seed (0: noise-free, then '
                    '1, 2, ...; to split the seeds over processes)')
    ap.add_argument('--floors', type=int, default=20)
    ap.add_argument('--t-end', type=float, default=30.0)
    ap.add_argument('--noise', type=float, default=0.01, help='fraction of each output RMS')
    ap.add_argument('--floor-noise', action='store_true',
                    help='run the floor on the plant with the same sensor noise (a fresh '
                    'realisation, the same for every model) instead of noise-free')
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    values = load_parameter_file(os.path.join(ROOT, 'config', 'beam.yaml'))
    values['output_model'] = 'physical'
    tv = ident.true_values(values)
    system = truth_system(values, args.truth, args.elements)
    clean = ident.record_plant(system, 1e-3, args.t_end, ident.chirp(1.0, 1.0, 120.0, 10.0),
                               damping_ratio=ident.TRUTH_DAMPING, source=args.truth)
    sigma = args.noise * np.sqrt(np.mean((clean.y - clean.y.mean(axis=0)) ** 2, axis=0))
    print(f'# truth {args.truth}{"" if args.truth == "modal" else f" {args.elements} elements"}'
          f', {args.t_end:g} s at 1 kHz, noise sigma {np.array2string(sigma, precision=3)}',
          flush=True)
    names = list(ident.DEFAULT_FREE)
    rows = []
    records = []
    for seed in range(args.first, args.first + args.seeds + (args.first == 0)):
        y = clean.y.copy()
        if seed:
            y += np.random.default_rng(seed).standard_normal(y.shape) * sigma
        rec = ident.Record(clean.t, clean.u, y, clean.input_names, clean.output_names)
        ts = time.monotonic()
        res = ident.identify(ident.check_record(rec, values), values)
        dt = time.monotonic() - ts
        rel = [res.value[i] / tv[n] - 1 for i, n in enumerate(names)]
        z = [(res.value[i] - tv[n]) / res.stderr[i] for i, n in enumerate(names)]
        rows.append((seed, rel, z, res.residual_rms, dt, res.values()))
        records.append(rec)
        print(f'seed {seed}: ' + ' '.join(f'{SYMBOL[n]} {r:+.2e} ({q:+.1f} se)'
                                          for n, r, q in zip(names, rel, z))
              + f' residual {res.residual_rms:.2e} {dt:.0f} s', file=sys.stderr, flush=True)
    floors = {}
    if args.floors:
        fs = sigma if args.floor_noise else None
        floors['truth'] = observer_floor(values, args.truth, args.elements, tv, fs)
        floors['config'] = observer_floor(values, args.truth, args.elements, {}, fs)
        for seed, *_, model in rows[:args.floors + (args.first == 0)]:
            floors[seed] = observer_floor(values, args.truth, args.elements, model, fs)
    print('\n| seed | ' + ' | '.join(SYMBOL[n] + ' (rel., se)' for n in names)
          + ' | residual | floor | floor / true |')
    print('|---' * (len(names) + 4) + '|')
    for seed, rel, z, rms, _, _ in rows:
        fl = floors.get(seed)
        cells = [f'{r:+.2e} ({q:+.1f})' for r, q in zip(rel, z)]
        extra = (f'{fl:.2e} | {fl / floors["truth"]:.2f}' if fl is not None else ' | ')
        print(f'| {seed or "noise-free"} | ' + ' | '.join(cells) + f' | {rms:.2e} | {extra} |')
    noisy = [r for r in rows if r[0]]
    inside = [all(abs(q) <= 3 for q in z) for _, _, z, _, _, _ in noisy]
    per = [sum(abs(r[2][i]) <= 3 for r in noisy) for i in range(len(names))]
    print(f'\nall five within 3 se: {sum(inside)} of {len(noisy)} seeds '
          f'({100 * sum(inside) / max(1, len(noisy)):.0f} %); per parameter: '
          + ', '.join(f'{SYMBOL[n]} {k}' for n, k in zip(names, per)))
    zs = np.array([r[2] for r in noisy])
    if zs.size:
        print('mean / std of (value - truth) / se: '
              + ', '.join(f'{SYMBOL[n]} {zs[:, i].mean():+.2f} / {zs[:, i].std():.2f}'
                          for i, n in enumerate(names)))
    if floors:
        ratio = [floors[s] / floors['truth'] for s in floors if isinstance(s, int) and s]
        print(f'floor ({"with the sensor noise" if args.floor_noise else "noise-free plant"}): '
              f'true values {floors["truth"]:.2e}, config {floors["config"]:.2e}, '
              f'calibrated noisy seeds: max {max(ratio):.2f}x, median '
              f'{np.median(ratio):.2f}x the true floor ({sum(r <= 10 for r in ratio)} of '
              f'{len(ratio)} within 10x)' if ratio else '')
    fit = [r[4] for r in rows]
    print(f'time: {time.monotonic() - t0:.0f} s in all, fit median {np.median(fit):.0f} s '
          f'per seed; load {os.getloadavg()[0]:.1f}')
    print('command: .venv/bin/python bench/identify_noise.py ' + ' '.join(argv or sys.argv[1:]))
    return 0


if __name__ == '__main__':
    sys.exit(main())
