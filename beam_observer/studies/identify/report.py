"""
What `identify` writes: the parameter file and the report PNG.

The ROS 2 parameter file of the identified keys (`parameter_file_text`,
`write_parameter_file`) and the report PNG (`plot_report`).
"""

from beam_observer.studies.identify.data import _cut
from beam_observer.studies.identify.model import UNITS
import numpy as np


def parameter_file_text(result, record, config=''):
    """
    Return the ROS 2 parameter file of the identified keys only (``/**: ros__parameters:``).

    Comments: where the data came from, how much was fitted, the residual,
    each value's standard error, and what was not identified.  Taken on top of
    the usual config (``--params-file`` of the CLI and of ``ros2 run``).
    """
    values = result.values()
    lines = ['# beam_observer: beam parameters identified by `beam-observer identify` '
             '(docs/identify.md).',
             '# Use on top of the usual config: beam-observer CMD --config config/beam.yaml '
             '--params-file THIS,',
             '# ros2 run beam_observer NODE --ros-args --params-file config/beam.yaml '
             '--params-file THIS.',
             f'# data: {_cut(record.source, 120)}: {record.t.size} samples at '
             f'{1 / result.dt:.6g} Hz ({record.duration:.6g} s), inputs '
             f'{", ".join(record.input_names)}, outputs {", ".join(record.output_names)}',
             f'# fitted: {result.n_samples} samples (every {result.every}), '
             f'{result.modes} model modes, {result.nfev} evaluations, {result.seconds:.1f} s',
             f'# residual RMS {result.residual_rms:.3e} of the outputs (weighted by their '
             f'RMS; {result.residual_rms_start:.3e} at the start values)']
    if config:
        lines.append(f'# start values: {_cut(config, 120)}')
    for n, s, v, e, ok in zip(result.names, result.start, result.value, result.stderr,
                              result.identified):
        if ok:
            lines.append(f'# {n}: {s:.10g} -> {v:.10g} +- {e:.2g} (one standard error)')
    for w in result.unidentified + result.warnings:
        lines.append(f'# warning: {_cut(w, 200)}')
    lines += ['/**:', '  ros__parameters:']
    groups = {}
    for key, v in values.items():
        head, _, rest = key.partition('.')
        groups.setdefault(head, []).append((rest, v))
    for head, items in groups.items():
        lines.append(f'    {head}:')
        for rest, v in items:
            i = result.names.index(f'{head}.{rest}')
            unit = UNITS.get(f'{head}.{rest}', '')
            lines.append(f'      {rest}: {v!r}   # +- {result.stderr[i]:.2g}'
                         + (f' {unit}' if unit else ''))
    if not values:
        lines.append('    {}')
    if 'beam.damping_ratio' in values:
        # config/beam.yaml gives controller_node a damping of its own in a block of its
        # own, which rcl applies after every /** block, a later file's included
        lines += ['# the same model damping for controller_node (its own block in '
                  'config/beam.yaml would win over /**)',
                  '/**/controller_node:', '  ros__parameters:', '    beam:',
                  f'      damping_ratio: {values["beam.damping_ratio"]!r}']
    return '\n'.join(lines) + '\n'


def write_parameter_file(path, result, record, config=''):
    """Write `parameter_file_text` to `path` (a new file: nothing is overwritten)."""
    with open(path, 'x', encoding='utf-8') as fh:
        fh.write(parameter_file_text(result, record, config))


def plot_report(path, result, record, window=0.5):
    """
    Write the report PNG: measured and modelled outputs, the residual, the parameters.

    Top: each output over the last `window` seconds fitted, measured and the
    model at the start and identified values; middle: the weighted residual
    of each output over the whole record; bottom: each parameter's change
    from its start with its standard error (1 sigma).
    """
    from beam_observer.studies.figures import pyplot
    plt = pyplot()
    prob = result.problem
    t = record.t[prob.used] - record.t[0]
    before = prob.outputs(np.zeros_like(result.x))
    after = prob.outputs(result.x)
    measured = prob.y / prob.weights
    r = measured.shape[1]
    fig = plt.figure(figsize=(11, 8.5))
    grid = fig.add_gridspec(3, r)
    last = t >= t[-1] - window
    for s in range(r):
        ax = fig.add_subplot(grid[0, s])
        ax.plot(t[last], measured[last, s], 'k', lw=1.6, label='measured')
        ax.plot(t[last], before[last, s], 'C3', lw=0.8, label='start values')
        ax.plot(t[last], after[last, s], 'C0--', lw=0.9, label='identified')
        ax.set_title(record.output_names[s], fontsize=9)
        ax.tick_params(labelsize=7)
        ax.set_xlabel('t (s)', fontsize=8)
        if s == 0:
            ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[1, :])
    res = (measured - after) * prob.weights
    for s in range(r):
        ax.plot(t, res[:, s], lw=0.5, label=record.output_names[s])
    ax.set_xlabel('t (s)')
    ax.set_ylabel('residual / output RMS')
    ax.set_title(f'residual after the fit: RMS {result.residual_rms:.2e} '
                 f'(start {result.residual_rms_start:.2e})', fontsize=9)
    ax.legend(fontsize=7, ncol=r)
    ax = fig.add_subplot(grid[2, :])
    ok = result.identified
    change = np.where(result.start != 0, result.value / np.where(result.start != 0,
                                                                 result.start, 1) - 1, 0)
    safe = np.where(result.start != 0, result.start, 1)
    err = np.where(result.start != 0, result.stderr / safe, 0)
    pos = np.arange(len(result.names))
    labels = [n.replace('beam.', '') for n in result.names]
    rel = [i for i in pos if ok[i] and result.start[i] != 0]
    ax.errorbar(pos[rel], 100 * change[rel], yerr=100 * np.nan_to_num(err[rel]), fmt='o',
                capsize=4)
    for i in pos:
        if not ok[i]:
            ax.annotate('not identified', (i, 0), ha='center', fontsize=8, color='C3')
        elif result.start[i] == 0:
            ax.annotate(f'{result.value[i]:.3g} +- {result.stderr[i]:.1g}', (i, 0),
                        ha='center', fontsize=8)
    ax.axhline(0, color='0.6', lw=0.8)
    ax.set_xticks(pos)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel('change from start (%), +- 1 s.e.')
    fig.suptitle(f'identify: {_cut(record.source, 80)}', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
