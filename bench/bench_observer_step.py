"""
Row 1: cost of one observer update, ``sampled`` vs dense and vs ``solve_ivp``.

The default beam (``r = 5`` outputs, ``k + 1 = 3`` inputs, ``h = 1`` ms,
``gamma_s = 6``) with ``N`` modes.  A plant started at the paper's initial
state and driven by a 2 Hz sine on the body force supplies a fixed sequence
of samples ``(y_k, u_k)``; every case below consumes that sequence, one
sample per call, so each call does the work of one real update:

- ours: ``Observer.step(y, u)``, method ``sampled``, as shipped (input
  validation included);
- before: the same update as first shipped (`legacy_observer`);
- dense: the same mathematics as one dense ``2N x 2N`` update
  ``z <- M z + G_y y + G_u u`` with ``M = exp(A h) (I + h C^T Gamma C)^-1``
  precomputed (no validation);
- solve_ivp: ``scipy.integrate.solve_ivp(method='Radau', rtol=1e-8)`` over
  one step of the continuous observer ``zbar' = (A - F C) zbar + B u + F y``
  with ``y, u`` held, three ways: as a user would call it (everything else
  default: ``atol = 1e-6``, Jacobian by finite differences); given the exact
  constant Jacobian ``A - F C`` (the strongest baseline); and given the
  Jacobian with ``atol`` scaled to the state.
"""

import math
import time

from beam_observer.core.beam import BeamParameters
from beam_observer.core.flow import ModalFlow
from beam_observer.core.modal import build_system
from beam_observer.core.observer import injection_matrix, Observer
from beam_observer.core.paper import PAPER_GAMMA, paper_initial_error
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.studies.atlas import sampled_error_map
from harness import Cell, Deadline, Goal, interleave, Section, Table
from legacy_observer import LegacyObserver
import numpy as np
from scipy.integrate import solve_ivp

NAME = 'observer_step'
TITLE = '1. Observer update cost per step (r = 5 outputs)'
DT = 1e-3
GAIN = PAPER_GAMMA
RTOL = 1e-8
SIGNAL = [InputSignal('sine', channel=0, amplitude=1.0, frequency=2.0)]


def samples(system, n_samples):
    """
    Return ``(ys, us, z0)``: a plant run's outputs, inputs and initial state.

    Parameters
    ----------
    system : ModalSystem
        The model.
    n_samples : int
        Number of steps.

    """
    z0 = paper_initial_error(system)
    plant = ModalPlant(system, DT, z0)
    ys = np.empty((n_samples, system.n_outputs))
    us = np.empty((n_samples, system.n_inputs))
    for k in range(n_samples):
        us[k] = input_vector(SIGNAL, system.n_inputs, plant.time)
        ys[k] = plant.output()
        plant.step(us[k])
    return ys, us, z0


def dense_update(system, gains):
    """
    Return ``(M, G_y, G_u)`` of the sampled update as dense matrices.

    ``z_{k+1} = M z_k + G_y y_k + G_u u_k``: the implicit injection, then the
    exact flow of ``A`` with ``u`` held (the same mathematics as ``sampled``).

    Parameters
    ----------
    system : ModalSystem
        The model.
    gains : ndarray, shape (r,)
        ``gamma_s``.

    """
    n = system.n_modes
    flow = ModalFlow(system.omega, system.b1, DT)
    k = injection_matrix(system.c1, np.asarray(gains, float), DT)
    m = sampled_error_map(system, gains, DT)
    rot_xi = np.hstack([np.diag(flow.cos), np.diag(flow.sin)])
    rot_eta = np.hstack([-np.diag(flow.sin), np.diag(flow.cos)])
    g_y = np.vstack([rot_xi[:, :n] @ k, rot_eta[:, :n] @ k])
    g_u = np.vstack([flow.input_xi, flow.input_eta])
    return m, g_y, g_u


class Cycle:
    """
    A stateful update driven through a fixed sample sequence, one sample per call.

    Parameters
    ----------
    update : callable
        ``update(y, u)``, called with the next sample.
    ys, us : ndarray
        The samples, reused cyclically.

    """

    def __init__(self, update, ys, us):
        self.update = update
        self.ys, self.us = ys, us
        self.k = 0

    def __call__(self):
        """Apply the update to the next sample."""
        k = self.k
        self.update(self.ys[k], self.us[k])
        self.k = (k + 1) % len(self.ys)


def cases_for(system, ys, us, z0_scale, ivp_cases, call_limit):
    """
    Build the timed cases for one ``N``.

    Parameters
    ----------
    system : ModalSystem
        The model.
    ys, us : ndarray
        Sample sequence.
    z0_scale : float
        ``max |z|`` of the plant, to scale the absolute tolerance.
    ivp_cases : dict of str to (float, bool)
        Case name to ``(atol, exact Jacobian given)`` of the ``solve_ivp`` cases.
    call_limit : float
        A ``solve_ivp`` call running longer than this (s) skips its case.

    Returns
    -------
    cases : dict of str to callable
    agree : float
        ``max |z_ours - z_dense| / max |z|`` after the sample sequence.

    """
    gains = [GAIN] * system.n_outputs
    ours = Observer(system, gains, DT, 'sampled')
    legacy = LegacyObserver(system, gains, DT)
    m, g_y, g_u = dense_update(system, gains)
    state = {'z': np.zeros(2 * system.n_modes)}

    def dense(y, u):
        state['z'] = m @ state['z'] + g_y @ y + g_u @ u

    for y, u in zip(ys, us):      # warm-up, and the two must agree
        ours.step(y, u)
        dense(y, u)
    agree = np.max(np.abs(ours.state - state['z'])) / z0_scale

    gen = system.error_generator(gains)
    f = system.gain_matrix(gains)
    b = system.b_matrix()
    cases = {'ours': Cycle(ours.step, ys, us), 'before': Cycle(legacy.step, ys, us),
             'dense': Cycle(dense, ys, us)}
    for name, obs in (('ours_split', Observer(system, gains, DT, 'sampled')),
                      ('before_split', LegacyObserver(system, gains, DT))):
        def split(y, u, obs=obs):
            obs.innovation(y)
            obs.correct(y)
            obs.propagate(DT, u)
        cases[name] = Cycle(split, ys, us)
    deadline = Deadline(call_limit)
    for name, (atol, with_jac) in ivp_cases.items():
        ivp = {'z': ours.state}
        jac = gen if with_jac else None

        def radau(y, u, ivp=ivp, atol=atol, jac=jac):
            forcing = b @ u + f @ y

            def rhs(t, z):
                deadline.check()
                return gen @ z + forcing
            deadline.start()
            sol = solve_ivp(rhs, (0.0, DT), ivp['z'], method='Radau', rtol=RTOL, atol=atol,
                            jac=jac)
            ivp['z'] = sol.y[:, -1]
        cases[name] = Cycle(radau, ys, us)
    return cases, agree


def time_cell(timing, limit):
    """
    Return the cell of a median time, or of the reason it is missing.

    Parameters
    ----------
    timing : Timing
        The measurements.
    limit : float
        The per-call limit (s) behind a skip.

    """
    if timing.samples:
        return Cell.time(timing.median)
    return Cell(f'skipped: > {limit:g} s per call', None)


def ratio_cell(timing, ours, limit):
    """
    Return the cell of ``baseline / ours``, a lower bound if the baseline was skipped.

    Parameters
    ----------
    timing : Timing
        The baseline's measurements.
    ours : float
        Our median (s).
    limit : float
        The per-call limit (s) behind a skip.

    """
    if timing.samples:
        return Cell.ratio(timing.median / ours)
    cell = Cell.ratio(limit / ours)
    return Cell('> ' + cell.text, cell.value)


def run(quick=False):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        Tiny sizes and repeats (the smoke test), no verdicts.

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    params = BeamParameters()
    sizes = (10, 40) if quick else (10, 40, 160, 640)
    repeats = 3 if quick else 9
    target = 0.002 if quick else 0.03
    ivp_budget = 0.3 if quick else 20.0
    call_limit = 0.5 if quick else 30.0
    table = Table(['N', 'ours: `sampled`', 'before optimisation', 'dense 2N x 2N',
                   'solve_ivp Radau as called by a user', 'Radau + exact Jacobian',
                   'Radau + Jacobian, atol scaled', 'dense / ours', 'Radau (user) / ours',
                   'Radau (Jacobian) / ours', 'Radau (atol scaled) / ours', 'before / ours',
                   'ours(N) / ours(40)', 'min Re lambda(A - FC)'])
    per_n, notes_n = {}, []
    for n in sizes:
        system = build_system(params, n)
        ys, us, z0 = samples(system, 200 if quick else 1000)
        scale = float(np.max(np.abs(z0)))
        ivp_cases = {'radau_user': (1e-6, False), 'radau_jac': (1e-6, True),
                     'radau_scaled': (RTOL * scale, True)}
        cases, agree = cases_for(system, ys, us, scale, ivp_cases, call_limit)
        budgets = dict.fromkeys(ivp_cases, ivp_budget)
        res = interleave(cases, repeats, target=target, budget=budgets)
        lam = np.linalg.eigvals(system.error_generator([GAIN] * system.n_outputs))
        per_n[n] = res
        notes_n.append(f'N = {n}: ours and dense agree to {agree:.1e} (max |difference| / '
                       f'max |z|) after {len(ys)} steps; scaled atol = {RTOL * scale:.1e}'
                       f'; max |Im lambda| = {np.max(np.abs(lam.imag)):.2e} 1/s' +
                       ''.join(f'; {k}: {v.skipped}' for k, v in res.items() if v.skipped))
        per_n[n]['min_re'] = float(np.min(lam.real))
    base = per_n[40]['ours'].median if 40 in per_n else math.nan
    for n in sizes:
        res = per_n[n]
        ours = res['ours'].median
        table.add(str(n), Cell.time(ours), Cell.time(res['before'].median),
                  Cell.time(res['dense'].median), time_cell(res['radau_user'], call_limit),
                  time_cell(res['radau_jac'], call_limit),
                  time_cell(res['radau_scaled'], call_limit),
                  Cell.ratio(res['dense'].median / ours),
                  ratio_cell(res['radau_user'], ours, call_limit),
                  ratio_cell(res['radau_jac'], ours, call_limit),
                  ratio_cell(res['radau_scaled'], ours, call_limit),
                  Cell.ratio(res['before'].median / ours),
                  Cell.ratio(ours / base), Cell.sci(res['min_re']))
    split = Table(['N', 'ours: innovation + correct + propagate', 'before optimisation',
                   'before / ours'])
    split.caption = ('The same update as the estimator of the observer node calls it (three '
                     'calls, for irregular sample times):')
    for n in sizes:
        res = per_n[n]
        split.add(str(n), Cell.time(res['ours_split'].median),
                  Cell.time(res['before_split'].median),
                  Cell.ratio(res['before_split'].median / res['ours_split'].median))
    goals = []
    if not quick:
        ratio = {k: per_n[40][k].median / per_n[40]['ours'].median
                 for k in ('radau_user', 'radau_jac', 'radau_scaled')}
        growth = per_n[640]['ours'].median / per_n[40]['ours'].median
        goals.append(Goal('at N = 40, at least 1000x faster than solve_ivp (Radau, rtol 1e-8) '
                          'as a user calls it', ratio['radau_user'] >= 1000,
                          f'{ratio["radau_user"]:.0f}x (other arguments default).'))
        goals.append(Goal('the same against the strongest solve_ivp setting (the exact '
                          'Jacobian given)', ratio['radau_jac'] >= 1000 and
                          ratio['radau_scaled'] >= 1000,
                          f'{ratio["radau_jac"]:.0f}x with atol = 1e-6, '
                          f'{ratio["radau_scaled"]:.0f}x with atol scaled to the state.'))
        goals.append(Goal('cost growth from N = 40 to N = 640 at most 4x', growth <= 4,
                          f'ours(640) / ours(40) = {growth:.2f}.'))
    notes = [
        'Medians over interleaved repeats (each repeat runs every case once, in '
        'rotated order); ratios are baseline / ours, from the same run. '
        f'Step h = {DT:g} s, gamma_s = {GAIN:g}, rtol = {RTOL:g}. '
        '"As called by a user": solve_ivp(f, (0, h), z, method="Radau", rtol=1e-8), so '
        'atol = 1e-6 and a finite-difference Jacobian (2N evaluations of f) at every '
        'call. "Exact Jacobian": jac = A - FC passed as a constant matrix, which Radau '
        'then never re-evaluates. "atol scaled" is rtol x max |z| of the plant state, so '
        'that every component is held to about 1e-8 of the size of the state; atol = '
        '1e-6 leaves components below 1e-6 uncontrolled (at N = 40 the paper-like '
        'initial state has components down to 8e-7). Each solve_ivp case stops after '
        f'{ivp_budget:g} s of measuring (fewer repeats, noted below) and is skipped if a '
        f'single call exceeds {call_limit:g} s.',
        'Stiffness: the eigenvalues of A - FC reach the "min Re" column; an '
        'explicit method would need steps below 2 / |min Re|. Radau is L-stable, so '
        'it copes, but every call pays step-size selection, a complex and a real LU '
        'of 2N x 2N matrices and Newton iterations.',
        '\n'.join(f'- {s}' for s in notes_n),
    ]
    return Section(NAME, TITLE, [table, split], goals, notes, time.perf_counter() - start)
