"""
A recording without ROS: the plant of a config run offline into a bag (the data of identify).

The stand-in for ``beam-observer synthesize`` (issue 21.1) until it lands:
``python -m beam_observer.recorded.synthetic --config FILE --t-end T -o BAG``
builds the plant exactly as ``plant_node`` does
(`beam_observer.core.projection.build_plant`: ``plant.model`` modal or fem,
``plant.modes``, ``plant.beam.*``, ``plant.damping_ratio``), drives it by
``plant.input.*`` clipped to ``plant.input_limits``, adds ``plant.noise.*``
and writes ``inputs`` and ``outputs`` (`beam_observer.recorded.signals.write_signals`)
stamped in plant time at ``plant.rate``.  Deterministic for a config.
"""

import argparse
import sys

from beam_observer.recorded.errors import BagError
import numpy as np


def synthesize(settings, t_end, initial='zero'):
    """
    Run the plant of `settings` for `t_end` s: ``(t, u, y, input_names, output_names)``.

    Parameters
    ----------
    settings : Settings
        ``plant.*`` as ``plant_node`` reads them.
    t_end : float
        Seconds of plant time (samples ``0, h, ..., t_end``, ``h = 1 / plant.rate``).
    initial : {'zero', 'paper'}
        The plant's start (`build_plant`).

    """
    from beam_observer.config.settings import input_limits
    from beam_observer.core.plant import MeasurementNoise
    from beam_observer.core.projection import build_plant
    dt = 1.0 / settings['plant.rate']
    plant = build_plant(settings, dt, initial).plant
    system = plant.system
    sigma = settings['plant.noise.sigma']
    if np.any(np.asarray(sigma) > 0):
        plant.noise = MeasurementNoise(sigma, system.n_outputs, settings['plant.noise.seed'])
    signal = settings.input_signal()
    limits = np.asarray(input_limits(settings), float)
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    u = np.zeros((n, system.n_inputs))
    y = np.empty((n, system.n_outputs))
    for k in range(n):
        u[k, signal.channel] = signal(t[k])
        np.clip(u[k], -limits, limits, out=u[k])
        y[k] = plant.output()
        plant.step(u[k])
    return t, u, y, tuple(system.input_names), tuple(system.output_names)


def main(argv=None):
    """``python -m beam_observer.recorded.synthetic --config FILE --t-end T -o BAG``."""
    from beam_observer.config.settings import load_parameter_file, Settings
    from beam_observer.core.errors import ParameterError
    from beam_observer.recorded.signals import write_signals
    p = argparse.ArgumentParser(prog='python -m beam_observer.recorded.synthetic',
                                description=__doc__.split('\n')[1])
    p.add_argument('--config', required=True)
    p.add_argument('--params-file', action='append', default=[],
                   help='parameter files on top of --config')
    p.add_argument('-p', '--set', action='append', default=[], metavar='KEY:=VALUE',
                   help='one parameter (YAML value), after the files')
    p.add_argument('--t-end', type=float, required=True)
    p.add_argument('-o', '--output', required=True, help='bag directory to write')
    args = p.parse_args(argv)
    try:
        import yaml
        values = load_parameter_file(args.config)
        for extra in args.params_file:
            values.update(load_parameter_file(extra))
        for item in args.set:
            key, sep, text = item.partition(':=')
            if not sep:
                raise ParameterError('-p', item, 'KEY:=VALUE')
            values[key] = yaml.safe_load(text)
        values.pop('beam.damping_ratio', None)      # the observer's, not the plant's
        st = Settings(values)
        st.check_plant()
        t, u, y, ins, outs = synthesize(st, args.t_end)
        write_signals(args.output, t, u, y, ins, outs,
                      custom={'beam_observer.synthetic': f'{args.config} t_end {args.t_end:g}'})
    except (ParameterError, BagError, OSError) as err:
        print(f'synthetic: error: {err}', file=sys.stderr)
        return 2
    print(f'wrote {args.output}: {t.size} samples of {", ".join(ins)} and {", ".join(outs)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
