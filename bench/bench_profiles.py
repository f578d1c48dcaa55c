"""
Profiles of the code behind rows 1-3, with pyinstrument (a sampling profiler).

They show where the time of each measured operation goes, and so what bounds
it: the observer update before and after the optimisation, its baseline
``solve_ivp`` over one step, the offline exact error, the spectrum and the
finite-element baseline.  Each profile is a call tree with seconds per
frame, trimmed to its top lines.
"""

import time

from beam_observer.core.beam import BeamParameters, solve_spectrum
from beam_observer.core.modal import build_system
from beam_observer.core.observer import Observer
from beam_observer.core.paper import PAPER_GAMMA, paper_initial_error
from beam_observer.studies.analysis import exact_error
import bench_observer_step
import bench_spectrum
from harness import Section
from legacy_observer import LegacyObserver
import numpy as np
from scipy.integrate import solve_ivp

try:
    from pyinstrument import Profiler
except ImportError:     # pragma: no cover - pyinstrument is in requirements.txt
    Profiler = None

NAME = 'profiles'
TITLE = 'Profiles (pyinstrument)'
MAX_LINES = 30


def profile(func, interval=1e-4, show_all=False):
    """
    Profile ``func()`` and return the call tree as text.

    Parameters
    ----------
    func : callable
        Called once, without arguments, under the profiler.
    interval : float
        Sampling interval (s).
    show_all : bool
        Show library frames too (numpy, scipy) instead of folding them.

    """
    profiler = Profiler(interval=interval)
    profiler.start()
    func()
    profiler.stop()
    text = profiler.output_text(unicode=False, color=False, show_all=show_all)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    body = [ln for ln in lines if not ln.lstrip().startswith(('_', '/', 'Profile at'))]
    return '\n'.join(body[:MAX_LINES] + (['...'] if len(body) > MAX_LINES else []))


def _observer_loop(obs, ys, us, rounds):
    def go():
        for _ in range(rounds):
            for y, u in zip(ys, us):
                obs.step(y, u)
    return go


def _radau_steps(system, ys, us, calls):
    gains = [bench_observer_step.GAIN] * system.n_outputs
    gen = system.error_generator(gains)
    f, b = system.gain_matrix(gains), system.b_matrix()

    def go():
        z = np.zeros(2 * system.n_modes)
        for y, u in zip(ys[:calls], us[:calls]):
            forcing = b @ u + f @ y
            z = solve_ivp(lambda t, x: gen @ x + forcing, (0.0, bench_observer_step.DT), z,
                          method='Radau', rtol=bench_observer_step.RTOL,
                          atol=1e-6, jac=gen).y[:, -1]
    return go


def run(quick=False):
    """
    Run the profiles.

    Parameters
    ----------
    quick : bool
        Short runs (the smoke test).

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    if Profiler is None:
        return Section(NAME, TITLE, notes=['pyinstrument is not installed: no profiles '
                                           '(`pip install pyinstrument`).'],
                       seconds=time.perf_counter() - start)
    params = BeamParameters()
    n_obs = 10 if quick else 40
    system = build_system(params, n_obs)
    ys, us, _ = bench_observer_step.samples(system, 1000)
    rounds = 2 if quick else 200
    gains = [bench_observer_step.GAIN] * system.n_outputs
    big = build_system(params, 40 if quick else 640)
    big_ys, big_us, _ = bench_observer_step.samples(big, 1000)
    n_err = 6 if quick else 40
    err_system = build_system(params, n_err)
    steps = 1000 if quick else 60000
    fem_elements = 100 if quick else 800
    cases = [
        (f'`Observer.step`, before optimisation (N = {n_obs}, {rounds * 1000} steps)',
         _observer_loop(LegacyObserver(system, gains, bench_observer_step.DT), ys, us, rounds)),
        (f'`Observer.step`, now (N = {n_obs}, {rounds * 1000} steps)',
         _observer_loop(Observer(system, gains, bench_observer_step.DT), ys, us, rounds)),
        (f'`Observer.step`, now (N = {big.n_modes}, {rounds * 1000} steps)',
         _observer_loop(Observer(big, gains, bench_observer_step.DT), big_ys, big_us, rounds)),
        (f'baseline: solve_ivp Radau over one step (N = {n_obs}, atol 1e-6, '
         f'{20 if quick else 200} calls)',
         _radau_steps(system, ys, us, 20 if quick else 200), True),
        (f'`exact_error` (N = {n_err}, {steps} steps)',
         lambda: exact_error(err_system, [PAPER_GAMMA] * err_system.n_outputs,
                             paper_initial_error(err_system), 1e-3, steps)),
        (f'`solve_spectrum` ({50 if quick else 500} modes)',
         lambda: solve_spectrum(params, 50 if quick else 500)),
        (f'finite elements ({fem_elements} elements, 50 modes)',
         lambda: bench_spectrum.fem(params, fem_elements, 50), True),
    ]
    notes = []
    for title, func, *show_all in cases:
        text = profile(func, show_all=bool(show_all))
        notes.append(f'<details><summary>{title}</summary>\n\n```\n{text}\n```\n</details>')
    return Section(NAME, TITLE, notes=notes, seconds=time.perf_counter() - start)
