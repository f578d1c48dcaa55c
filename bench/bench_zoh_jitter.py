"""
Row 6: cost of one ``zoh`` update under sample-stamp jitter.

The default beam (``r = 5``, ``h = 1`` ms, ``gamma_s = 6``) with ``N`` modes,
one ``Observer.step(y, u, tau)`` per call with ``method: zoh``:

- nominal: ``tau = h`` every step (the cached matrices);
- jittered (ours): ``tau = h + U(-20, 20) us``, a new step length every
  sample, through the eigendecomposition of ``A - F C`` (`ZohFlow.advance`);
- jittered, before: the same steps, each with the Van Loan ``expm`` that
  every new ``tau`` cost before (`beam_observer.core.zoh.van_loan`).

The three run through the same samples and must end at the same estimate.
"""

import time

from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system
from beam_observer.core.observer import Observer
from beam_observer.core.paper import PAPER_GAMMA
from beam_observer.core.zoh import van_loan
from bench_observer_step import Cycle, samples
from harness import Cell, Goal, interleave, Section, Table
import numpy as np

NAME = 'zoh_jitter'
TITLE = '6. zoh update cost under +-20 us stamp jitter (r = 5 outputs)'
DT = 1e-3
GAIN = PAPER_GAMMA
JITTER = 20e-6


def cases_for(system, ys, us, taus):
    """
    Return the timed cases (name to callable) for one ``N``, and their agreement.

    The cases consume the samples `ys`, `us` and the step lengths `taus`
    cyclically; the agreement is ``max |z_ours - z_before| / max
    |z_before|`` after one pass.
    """
    gains = [GAIN] * system.n_outputs
    gamma = np.asarray(gains)
    nominal = Observer(system, gains, DT, 'zoh')
    ours = Observer(system, gains, DT, 'zoh')
    state = {'z': np.zeros(2 * system.n_modes), 'k': 0}

    def before(y, u):
        k = state['k']
        phi, gam_u, gam_y = van_loan(system, gamma, taus[k])
        state['z'] = phi @ state['z'] + gam_y @ y + gam_u @ u
        state['k'] = (k + 1) % len(taus)

    step = {'k': 0}

    def jittered(y, u):
        k = step['k']
        ours.step(y, u, taus[k])
        step['k'] = (k + 1) % len(taus)

    for y, u in zip(ys, us):
        jittered(y, u)
        before(y, u)
    agree = float(np.max(np.abs(ours.state - state['z'])) / np.max(np.abs(state['z'])))
    cases = {'nominal': Cycle(nominal.step, ys, us), 'jittered': Cycle(jittered, ys, us),
             'before': Cycle(before, ys, us)}
    return cases, agree


def run(quick=False):
    """Time row 6 and return its `Section` (`quick`: N = 6, 16 only, few repeats, no goal)."""
    start = time.perf_counter()
    params = BeamParameters()
    sizes = (6, 16) if quick else (6, 16, 40)
    repeats = 3 if quick else 9
    target = 0.002 if quick else 0.03
    n_samples = 50 if quick else 400
    rng = np.random.default_rng(0)
    table = Table(['N', 'nominal step', 'jittered: ours', 'jittered: before (expm per step)',
                   'ours jittered / nominal', 'before / ours', 'agreement after the run'])
    ratios = {}
    for n in sizes:
        system = build_system(params, n)
        ys, us, _ = samples(system, n_samples)
        taus = DT + rng.uniform(-JITTER, JITTER, n_samples)
        cases, agree = cases_for(system, ys, us, taus)
        res = interleave(cases, repeats, target=target)
        nom, ours, before = (res[k].median for k in ('nominal', 'jittered', 'before'))
        ratios[n] = ours / nom
        table.add(str(n), Cell.time(nom), Cell.time(ours), Cell.time(before),
                  Cell.ratio(ours / nom), Cell.ratio(before / ours), Cell.sci(agree))
    goals = []
    if not quick:
        goals.append(Goal('at N = 40 a jittered zoh step costs at most 3x a nominal one',
                          ratios[40] <= 3, f'{ratios[40]:.2f}x.'))
    notes = [
        'Medians over interleaved repeats; ratios from the same run. Step h = '
        f'{DT:g} s +- {JITTER * 1e6:g} us (uniform), gamma_s = {GAIN:g}, output_model '
        'paper. "Agreement" is max |z_ours - z_before| / max |z| after the '
        f'{n_samples} jittered steps (the eigendecomposition against expm of the Van Loan '
        'block).',
    ]
    return Section(NAME, TITLE, [table], goals, notes, time.perf_counter() - start)
