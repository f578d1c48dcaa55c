"""
Figures of the studies and the CLI (simulation, decay atlas, gains, noise, spillover, replay).

The one plotting module: matplotlib is imported on the first figure and its
Agg backend set up once (`pyplot`), so importing this module costs nothing and
the model stays free of it.
"""

import functools

from beam_observer.core.paper import PAPER_GAINS, PAPER_GAMMA, PAPER_MODES
from beam_observer.studies.atlas import slowest_eigenvalue
import numpy as np


@functools.lru_cache(maxsize=None)
def pyplot():
    """``matplotlib.pyplot`` with the Agg backend, set up once for every figure."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save(fig, path, dpi=110):
    """Lay out `fig`, write it to `path` (PNG) and close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)


def _edges(values, log):
    v = np.log10(values) if log else np.asarray(values, float)
    if v.size == 1:
        e = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        mid = 0.5 * (v[1:] + v[:-1])
        e = np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])
    return 10 ** e if log else e


def plot_atlas(path, atlas):
    """
    Heat maps of ``log10 sigma`` and of the limiting mode over ``(gamma, N)``.

    Parameters
    ----------
    path : str
        PNG to write.
    atlas : Atlas
        From `beam_observer.studies.atlas.decay_atlas`.

    """
    plt = pyplot()
    n_models, n_methods = len(atlas.output_models), len(atlas.methods)
    size = (4.2 * 2 * n_methods, 3.6 * n_models)
    fig, axes = plt.subplots(n_models, 2 * n_methods, figsize=size, squeeze=False)
    ge, ne = _edges(atlas.gammas, True), _edges(atlas.modes, False)
    for a, model in enumerate(atlas.output_models):
        for b, method in enumerate(atlas.methods):
            label = 'continuous' if method == 'exact' else f'sampled h = {atlas.dt:g} s'
            ax = axes[a, b]
            rate = np.log10(np.maximum(atlas.rate[a, b], 1e-300))
            im = ax.pcolormesh(ge, ne, rate, shading='flat', cmap='viridis')
            fig.colorbar(im, ax=ax, label='log10 sigma (1/s)')
            ax.set_title(f'{model}, {label}: rate', fontsize=9)
            ax = axes[a, n_methods + b]
            frac = atlas.slowest_mode[a, b] / atlas.modes[:, None]
            im = ax.pcolormesh(ge, ne, frac, shading='flat', cmap='magma', vmin=0, vmax=1)
            fig.colorbar(im, ax=ax, label='limiting mode j / N')
            ax.set_title(f'{model}, {label}: limiting mode', fontsize=9)
    for ax in axes.flat:
        ax.set_xscale('log')
        ax.set_xlabel('gamma (uniform)')
        ax.set_ylabel('N')
    save(fig, path, 100)


def plot_atlas_fit(path, atlas, fits, gammas=PAPER_GAINS):
    """
    Log-log ``sigma`` against ``N`` with the fitted power laws over their ranges.

    Parameters
    ----------
    path : str
        PNG to write.
    atlas : Atlas
        The rates.
    fits : dict
        ``(model, method, gamma) -> PowerLawFit``.
    gammas : sequence of float
        The gains to draw (those present in the atlas).

    """
    plt = pyplot()
    n_models, n_methods = len(atlas.output_models), len(atlas.methods)
    fig, axes = plt.subplots(n_models, n_methods, figsize=(6.2 * n_methods, 4.4 * n_models),
                             squeeze=False)
    picks = [k for k, g in enumerate(atlas.gammas) if any(np.isclose(g, gammas))]
    if not picks:
        picks = list(range(0, atlas.gammas.size, max(1, atlas.gammas.size // 3)))
    for a, model in enumerate(atlas.output_models):
        for b, method in enumerate(atlas.methods):
            ax = axes[a, b]
            for k in picks:
                g = atlas.gammas[k]
                line, = ax.loglog(atlas.modes, atlas.rate[a, b, :, k], '.', ms=3,
                                  label=f'gamma = {g:g}')
                fit = fits.get((model, method, float(g)))
                if fit is not None:
                    n = np.geomspace(fit.n_lo, fit.n_hi, 50)
                    ax.loglog(n, fit.prefactor * n ** fit.exponent, '-', color=line.get_color(),
                              lw=1.2, label=f'  fit N^{fit.exponent:.2f} on [{fit.n_lo}, '
                              f'{fit.n_hi}]')
            label = 'continuous' if method == 'exact' else f'sampled h = {atlas.dt:g} s'
            ax.set_title(f'output model {model}, {label}', fontsize=10)
            ax.set_xlabel('N (modes)')
            ax.set_ylabel('sigma (1/s), ||e|| ~ exp(-sigma t)')
            ax.grid(True, which='both', alpha=0.3)
            ax.legend(fontsize=7)
    save(fig, path, 100)


def plot_gain_sweep(path, curves, title):
    """
    Rate of ``||e||`` against a uniform gain, with asymptotes and tuned rates.

    Parameters
    ----------
    path : str
        PNG to write.
    curves : list of dict
        Each: ``label``, ``gamma`` (array), ``rate`` (array), optional
        ``small`` (slope-1 asymptote coefficient: ``rate ~ small * gamma``),
        ``tuned`` (rate of the tuned per-output gains).
    title : str
        Figure title.

    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    for c in curves:
        line, = ax.loglog(c['gamma'], c['rate'], '-', lw=1.6, label=c['label'])
        if c.get('small'):
            g = np.asarray(c['gamma'])
            g = g[g <= c['gamma'][np.argmax(c['rate'])]]
            ax.loglog(g, c['small'] * g, ':', color=line.get_color(), lw=1)
        if c.get('tuned'):
            ax.axhline(c['tuned'], color=line.get_color(), ls='--', lw=1)
            ax.annotate(f'tuned per output: {c["tuned"]:.3g}', (c['gamma'][0], c['tuned']),
                        color=line.get_color(), fontsize=8, va='bottom')
    ax.axvline(PAPER_GAMMA, color='grey', lw=0.8, ls='-.')
    ax.text(PAPER_GAMMA, ax.get_ylim()[0], f' gamma = {PAPER_GAMMA:g}', color='grey',
            fontsize=8, va='bottom')
    ax.set_xlabel('uniform gamma (every output)')
    ax.set_ylabel('sigma (1/s), ||e|| ~ exp(-sigma t)')
    ax.set_title(title, fontsize=10)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path, 100)


def plot_noise(path, studies, dt, record_every):
    """
    ``||e||^2`` against time for each observer, and RMS against ``N``.

    Parameters
    ----------
    path : str
        PNG to write.
    studies : dict
        ``N -> list of NoiseResult`` (with traces).
    dt : float
        Sample step (s).
    record_every : int
        Trace stride in steps.

    """
    plt = pyplot()
    ns = sorted(studies)
    fig, axes = plt.subplots(1, len(ns) + 1, figsize=(4.6 * (len(ns) + 1), 4.2), squeeze=False)
    for ax, n in zip(axes[0], ns):
        for r in studies[n]:
            t = np.arange(1, len(r.trace) + 1) * dt * record_every
            line, = ax.semilogy(t, r.trace, lw=0.8, label=r.name)
            ax.axhline(r.theory_ms, color=line.get_color(), ls='--', lw=0.8)
        ax.set_title(f'N = {n}: ||e||^2 (dashed: tr P)', fontsize=10)
        ax.set_xlabel('t (s)')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    ax = axes[0, -1]
    names = [r.name for r in studies[ns[0]]]
    for i, name in enumerate(names):
        rms = [studies[n][i].measured_rms for n in ns]
        theory = [studies[n][i].theory_rms for n in ns]
        line, = ax.semilogy(ns, rms, 'o-', label=f'{name} (measured)')
        ax.semilogy(ns, theory, 'x--', color=line.get_color(), lw=0.8)
    ax.set_xlabel('N (modes)')
    ax.set_ylabel('RMS ||e|| after convergence')
    ax.set_title('RMS error (x: theory)', fontsize=10)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, path, 100)


def plot_simulation(path, t, results, system, method):
    """Log-scale ``||e||^2`` per gain; with N = 6 also Delta_1..Delta_6 (Fig. 1)."""
    plt = pyplot()
    with_modes = system.n_modes == 6 and any(e is not None for _, e in results.values())
    fig, axes = plt.subplots(2 if with_modes else 1, 1, figsize=(8, 7 if with_modes else 4.2),
                             squeeze=False)
    ax = axes[0, 0]
    stride = max(1, t.size // 4000)
    for g, (norm, _) in results.items():
        ax.semilogy(t[::stride], norm[::stride], label=f'gamma = {g:g}')
    ax.set_xlabel('t (s)')
    ax.set_ylabel('||e_N(t)||^2')
    ax.set_title(f'Observation error, N = {system.n_modes}, {method}, '
                 f'output model {system.output_model}')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend()
    if with_modes:
        g, (_, e) = next((g, r) for g, r in results.items() if r[1] is not None)
        ax = axes[1, 0]
        for j in range(6):
            ax.plot(t[::stride], e[::stride, j], label=f'Delta_{j + 1}')
        ax.set_xlabel('t (s)')
        ax.set_ylabel('Delta_j(t)')
        ax.set_title(f'First six modal errors, gamma = {g:g} (Fig. 1 of the paper)')
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=3)
    save(fig, path)


def plot_tune(path, st, system, method, dt, result):
    """
    Rate against uniform gamma for this N (and the paper's N = 6, 16, 40 when smaller).

    `st` is the settings (its ``system``), `result` the tuned gains of
    `beam_observer.studies.tuning` (its ``rate`` is marked on the curve of N).
    """
    gammas = np.geomspace(1e-4, 1e5, 91)
    curves = []
    full = st.system(max(max(PAPER_MODES), system.n_modes))
    for n in sorted({*PAPER_MODES, system.n_modes}):
        sub = full.truncated(n)
        rate = [slowest_eigenvalue(sub, [g] * sub.n_outputs, method, dt).rate for g in gammas]
        small = 0.5 * np.min(np.sum(sub.c1 ** 2, axis=0))
        curves.append({'label': f'N = {n}', 'gamma': gammas, 'rate': np.array(rate),
                       'small': small,
                       'tuned': result.rate if n == system.n_modes else None})
    how = 'continuous' if method == 'exact' else f'sampled, h = {dt:g} s'
    plot_gain_sweep(path, curves, f'Decay rate vs uniform gamma ({how}, output model '
                    f'{system.output_model}); dotted: gamma min_j sum_s c_sj^2 / 2')


def plot_spillover(path, rows, st):
    """Floors against gamma, one line per (N, input): ||e_N||^2, state_error_sq, deflection."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    nominal = [r for r in rows if r['case'] == 'nominal']
    styles = {'sine': '-o', 'chirp': '--s'}
    sizes = sorted({r['modes'] for r in nominal})
    colors = {n: f'C{i}' for i, n in enumerate(sizes)}
    for kind in sorted({r['input'] for r in nominal}, reverse=True):
        for n in sizes:
            sel = sorted((r for r in nominal if r['input'] == kind and r['modes'] == n),
                         key=lambda r: r['gamma'])
            g = [r['gamma'] for r in sel]
            for ax, key in zip(axes, ('e_norm_sq', 'state_error_sq', 'deflection_error')):
                ax.loglog(g, [r[key] for r in sel], styles.get(kind, '-'), color=colors[n],
                          label=f'N = {n}, {kind}')
                falling = [r for r in sel if not 0.5 <= r['settling'] <= 2.0]
                ax.loglog([r['gamma'] for r in falling], [r[key] for r in falling], 'o',
                          ms=12, mfc='none', mec='k')
    for ax, title in zip(axes, ('||e_N||^2 floor', 'state_error_sq floor',
                                'deflection_error floor (m)')):
        ax.set_xlabel('gamma')
        ax.set_title(title)
        ax.grid(True, which='both', alpha=0.3)
    axes[0].legend(fontsize=8, title='ringed: not settled')
    fig.suptitle(f'Spillover floors, plant {st["plant.model"]} {st["plant.modes"]} modes, '
                 f'output model {st["output_model"]}')
    save(fig, path)


def plot_replay(path, runs, title):
    """
    Plot the error measures (or, without a truth, the innovation) of replays against time.

    Parameters
    ----------
    path : str
        PNG to write.
    runs : list of (Settings, ReplayResult)
        One line per run (e.g. one per gain).
    title : str
        The bag.

    """
    plt = pyplot()
    truth = all(any(m is not None for m in res.measures) for _, res in runs)
    keys = (('error_norm_sq', '||e_N||^2'), ('state_error_sq', 'state_error_sq'),
            ('deflection_error', 'deflection_error (m)')) if truth else \
        (('innovation', '|y - C1 xibar|^2 (innovation)'),)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.8 * len(keys), 4.0), squeeze=False)
    for st, res in runs:
        label = (f'{st["observer.method"]}, gains '
                 + ('/'.join(f'{g:g}' for g in sorted(set(st.gains.tolist())))))
        if truth:
            pairs = [(t, m) for t, m in zip(res.stamps, res.measures) if m is not None]
            t = np.array([p[0] for p in pairs]) / 1e9
            vals = np.array([p[1] for p in pairs])
        else:
            t = np.array(res.innovation_stamps) / 1e9
            vals = np.array([[float(np.dot(v, v))] for v in res.innovations])
        for k, ax in enumerate(axes[0]):
            ax.semilogy(t - t[0], vals[:, k], label=label)
    for ax, (_, name) in zip(axes[0], keys):
        ax.set_xlabel('t - t_0 (s, stamps)')
        ax.set_title(name)
        ax.grid(True, which='both', alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f'replay of {title}')
    save(fig, path)


def plot_demo(path, t, e, offline=None):
    """
    ``make demo``: ``||e||^2`` of the three nodes against simulated time.

    `offline` (a dict with ``t``, ``e`` and ``floor``): the same plant and
    observer run in one process, drawn dashed, with its floor.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ax.semilogy(t, e, label='live: error_norm_sq over DDS')
    if offline is not None:
        ax.semilogy(offline['t'], offline['e'], color='0.5', ls='--', lw=1,
                    label='offline: the same plant and observer, one process')
        ax.axhline(offline['floor'], color='tab:red', ls=':', lw=1,
                   label=f'offline floor {offline["floor"]:.2e}')
        ax.legend(fontsize=8)
    ax.set_xlabel('t (s, simulated)')
    ax.set_ylabel('||z - zbar||^2')
    ax.set_title('beam_observer demo: three ROS 2 nodes over DDS (error_norm_sq)')
    ax.grid(True, which='both', alpha=0.3)
    save(fig, path)


def plot_control_demo(path, runs):
    """``make demo-control``: the beam's energy, controller off and on (`runs` by label)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for (label, run), color in zip(runs.items(), ('0.45', 'tab:blue')):
        ax.semilogy(run['t'], run['energy'], color=color, label=f'{label}: every mode')
        ax.semilogy(run['t'], run['energy_1_4'], color=color, ls='--',
                    label=f'{label}: modes 1-4')
    ax.set_xlabel('t (s, simulated)')
    ax.set_ylabel('vibration energy |z|^2 / 2 (J)')
    ax.set_title('beam_observer demo-control: free vibration, controller off and on')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path)
