"""
The spillover study: the plant and an observer side by side, and the floor of the error.

`simulate_spillover` steps a plant built by
`beam_observer.core.projection.build_plant` and an observer together and
records the three error measures of `beam_observer.core.projection`;
`spillover_study` runs it for every input, sensitivity case, ``N`` and
``gamma`` and reports the floors (``beam-observer spillover``).
"""

from beam_observer.core.projection import build_plant
import numpy as np


def simulate_spillover(setup, observer, n_steps, signals=(), record_every=1, progress=None,
                       limits=None):
    """
    Step the plant and an observer side by side and record the three measures.

    Parameters
    ----------
    setup : PlantSetup
        The plant and its projection.
    observer : Observer
        Of ``N <= plant.modes`` modes of the observer's beam, stepping at the
        plant's ``dt``.
    n_steps : int
        Number of steps.
    signals : sequence of InputSignal
        The plant's input (also given to the observer).  The observer sees
        the plant's `output`, with its measurement noise if the plant has one
        (`build_plant` with ``noise=True``); the measures are against the
        plant's true state.
    record_every : int
        Record every this many steps (and at step 0).
    progress : callable, optional
        ``progress(fraction)`` about 20 times.
    limits : array_like, optional
        The actuator limits (``plant.input_limits``): the input is clipped to
        them as the plant node clips it (`PlantDrive`); None: not clipped.

    Returns
    -------
    t, e_norm_sq, state_error_sq, deflection_error : ndarray
        At the recorded steps.

    """
    from beam_observer.core.plant import PlantDrive
    plant = setup.plant
    drive = PlantDrive(signals, plant.system.n_inputs, limits)
    n_rec = n_steps // record_every + 1
    out = np.empty((4, n_rec))
    every = max(1, n_steps // 20)

    def record(i):
        m = setup.measures(setup.true_state(), observer.state)
        out[:, i] = plant.time, m.e_norm_sq, m.state_error_sq, m.deflection_error

    record(0)
    for k in range(n_steps):
        u = drive(plant.time)
        observer.step(plant.output(), u)
        plant.step(u)
        if (k + 1) % record_every == 0:
            record((k + 1) // record_every)
        if progress is not None and ((k + 1) % every == 0 or k + 1 == n_steps):
            progress((k + 1) / n_steps)
    return tuple(out)


# -- the study of the floor -----------------------------------------------------
SENSITIVITY_CASES = ('nominal', 'EI +2%', 'EI -2%', 'body mass +10%', 'body mass -10%',
                     'sensor 1 +5 mm')


def perturbation(settings, case):
    """Return the ``plant.beam.*`` overrides of one `SENSITIVITY_CASES` entry."""
    beam = settings.beam
    if case == 'nominal':
        return {}
    if case.startswith('EI'):
        return {'plant.beam.bending_stiffness':
                beam.bending_stiffness * (1.02 if '+' in case else 0.98)}
    if case.startswith('body mass'):
        return {'plant.beam.body_mass': beam.body_mass * (1.1 if '+' in case else 0.9)}
    if case == 'sensor 1 +5 mm':
        return {'plant.beam.sensor_positions':
                [beam.sensor_positions[0] + 0.005, *beam.sensor_positions[1:]]}
    raise ValueError(f'unknown case {case!r}')


def input_signals(settings, kind, t_end):
    """
    Return the study's input on ``plant.input.channel`` with ``plant.input.amplitude``.

    ``sine``: ``plant.input.frequency``; ``chirp``: 2 to 50 Hz, swept in
    ``t_end / 3`` and repeated, so that the last third (where the floor is
    measured) is one whole sweep.
    """
    from beam_observer.core.plant import InputSignal
    channel, amplitude = settings['plant.input.channel'], settings['plant.input.amplitude']
    if kind == 'sine':
        return [InputSignal('sine', channel, amplitude, settings['plant.input.frequency'])]
    if kind == 'chirp':
        return [InputSignal('chirp', channel, amplitude, 2.0, 50.0, t_end / 3.0)]
    raise ValueError(f'unknown input {kind!r}')


def floor(values):
    """Return the steady floor of a record: the median over its last third."""
    values = np.asarray(values)
    return float(np.median(values[-max(1, values.size // 3):]))


def settling(values):
    """
    Return the floor over the median of the middle third of a record.

    Near 1: the record has settled on its floor; well below 1 (say < 0.5):
    it was still falling, and `floor` is an upper bound, not the floor;
    well above 1 (> 2): still rising (a resonance building up).
    """
    values = np.asarray(values)
    third = max(1, values.size // 3)
    middle = float(np.median(values[third:values.size - third] if values.size > 2 else values))
    return floor(values) / middle if middle > 0 else 1.0


def spillover_study(settings, modes, gains, dt, t_end, inputs=('sine', 'chirp'),
                    cases=SENSITIVITY_CASES, sensitivity_inputs=('sine',), method='sampled',
                    record_every=10, progress=None):
    """
    Floors of the three measures for every (input, case, N, gamma).

    Parameters
    ----------
    settings : Settings
        ``plant.modes`` (``>= max(modes)``), ``plant.model``, the beams.
    modes : sequence of int
        Observer sizes ``N``.
    gains : sequence of float
        Uniform ``gamma`` values.
    dt, t_end : float
        Step and run length (s).
    inputs : sequence of {'sine', 'chirp'}
        Inputs of the nominal plant.
    cases : sequence of str
        `SENSITIVITY_CASES` entries; the perturbed ones are run with the
        `sensitivity_inputs` only.
    sensitivity_inputs : sequence of str
        Inputs of the perturbed plants.
    method : {'sampled', 'zoh'}
        Observer integrator.
    record_every : int
        Steps between recorded values.
    progress : callable, optional
        ``progress(fraction, label)`` after every run.

    Returns
    -------
    list of dict
        Keys ``input, case, modes, gamma, e_norm_sq, state_error_sq,
        deflection_error, e_norm_sq_start, settling`` (`settling` of
        ``||e_N||^2``: below 0.5 the run was too short to reach the floor).

    """
    from beam_observer.core.observer import Observer
    n_steps = int(round(t_end / dt))
    plan = [(case, kind) for case in cases
            for kind in (inputs if case == 'nominal' else sensitivity_inputs)]
    total, done, rows = len(plan) * len(modes) * len(gains), 0, []
    for case, kind in plan:
        st = type(settings)({**settings.values, **perturbation(settings, case)})
        setup = build_plant(st, dt)
        signals = input_signals(st, kind, t_end)
        for n in modes:
            system = setup.observer_system.truncated(n)
            for g in gains:
                setup.restart()
                # the model's damping (beam.damping_ratio, e.g. identified), not the plant's
                obs = Observer(system, [g] * system.n_outputs, dt, method,
                               damping_ratio=st['beam.damping_ratio'])
                _, e2, s2, dw = simulate_spillover(setup, obs, n_steps, signals, record_every)
                rows.append({'input': kind, 'case': case, 'modes': n, 'gamma': g,
                             'e_norm_sq': floor(e2), 'state_error_sq': floor(s2),
                             'deflection_error': floor(dw), 'e_norm_sq_start': e2[0],
                             'settling': settling(e2)})
                done += 1
                if progress is not None:
                    progress(done / total, f'{kind} {case} N={n} gamma={g:g}')
    return rows
