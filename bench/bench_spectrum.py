"""
Row 3: the spectral problem, 500 modes, vs the finite-element model.

- ours: `beam_observer.core.beam.solve_spectrum` for 500 modes (roots of the
  derived frequency condition, bracketed by interlacing; shapes normalised
  by quadrature), timed whole;
- baseline: the independent Hermite-cubic finite-element model of
  `beam_observer.core.fem` (it shares no code with the spectral solver), with
  the element count doubled until its first 50 frequencies stop improving or
  the next refinement would exceed the time budget.

Accuracy of ours: every root is checked against the same frequency condition
evaluated in 50-digit arithmetic (mpmath): one Newton step from our root, in
the local coordinate ``mu = n pi / l + delta`` that keeps ``sin(mu l)``
exact, estimates its error.  That the condition itself is right is what the
finite-element model checks: its first 50 frequencies converge to ours at
the rate of the method (``h^4``, a factor 16 per doubling).
"""

import math
import time

from beam_observer.core.beam import BeamParameters, solve_spectrum
from beam_observer.core.fem import fem_frequencies
from harness import Cell, Goal, Section, Table, timed
import mpmath
import numpy as np

NAME = 'spectrum'
TITLE = '3. Spectral problem: 500 modes vs the finite-element model'
TARGET = 1e-10


def frequency_condition_mp(params):
    """
    Return ``f(n, delta)``, the derived frequency condition in mpmath.

    ``D(mu) + 2 EI mu^3 / (kappa - omega^2 m)`` at ``mu = n pi / l + delta``
    (see `beam_observer.core.beam`), at the current mpmath precision.

    Parameters
    ----------
    params : BeamParameters
        The beam.

    """
    p = params
    l, s = mpmath.mpf(p.length), mpmath.mpf(p.body_position)
    t = l - s
    ei, rho = mpmath.mpf(p.bending_stiffness), mpmath.mpf(p.linear_density)
    m, kappa = mpmath.mpf(p.body_mass), mpmath.mpf(p.spring_stiffness)

    def f(n, delta):
        mu = n * mpmath.pi / l + delta
        sin_ml = (-1) ** int(n) * mpmath.sin(delta * l)
        d = (mpmath.sin(mu * s) * mpmath.sin(mu * t) / sin_ml
             - mpmath.sinh(mu * s) * mpmath.sinh(mu * t) / mpmath.sinh(mu * l))
        return d + 2 * ei * mu ** 3 / (kappa - m * ei * mu ** 4 / rho)
    return f


def root_errors(spectrum, modes, dps=50):
    """
    Estimate the relative error of ``omega_j`` for the given modes.

    Parameters
    ----------
    spectrum : Spectrum
        Our solution.
    modes : sequence of int
        0-based mode indices to check.
    dps : int
        Decimal digits of the check.

    Returns
    -------
    ndarray
        ``|omega_j - omega_j^exact| / omega_j`` (twice that of ``mu``).

    """
    p = spectrum.params
    out = []
    with mpmath.workdps(dps):
        f = frequency_condition_mp(p)
        for j in modes:
            mu = float(spectrum.mu[j])
            n = int(round(mu * p.length / math.pi))
            if spectrum.node_mode[j]:
                exact = n * mpmath.pi / p.length
                out.append(float(2 * abs(mpmath.mpf(mu) - exact) / exact))
                continue
            sign = 1.0 if n % 2 == 0 else -1.0
            delta = mpmath.asin(sign * float(spectrum.sin_mu_l[j])) / p.length
            g = lambda x, n=n: f(n, x)     # noqa: E731
            step = g(delta) / mpmath.diff(g, delta)
            mu_exact = n * mpmath.pi / p.length + delta - step
            # our omega comes from the double mu; compare it, not delta
            out.append(float(2 * abs(mpmath.mpf(mu) - mu_exact) / mu_exact))
    return np.array(out)


def fem(params, n_elements, n_modes):
    """
    Return the first `n_modes` finite-element frequencies with `n_elements`.

    Parameters
    ----------
    params : BeamParameters
        The beam.
    n_elements : int
        Element count.
    n_modes : int
        Frequencies wanted.

    """
    p = params
    return fem_frequencies(p.length, p.body_position, p.linear_density, p.bending_stiffness,
                           p.body_mass, p.spring_stiffness, n_elements, n_modes)


def run(quick=False):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        50 modes, a few refinements (the smoke test), no verdicts.

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    params = BeamParameters()
    n_modes = 50 if quick else 500
    n_fem = 10 if quick else 50
    budget = 2.0 if quick else 60.0
    first_elements = 25 if quick else 50

    ours_times, spec = [], None
    for _ in range(2 if quick else 5):
        spec, t = timed(lambda: solve_spectrum(params, n_modes))
        ours_times.append(t)
    ours_time = float(np.median(ours_times))
    small_time = float(np.median([timed(lambda: solve_spectrum(params, n_fem))[1]
                                  for _ in range(5)]))
    check = range(n_modes) if not quick else (0, 1, n_modes // 2, n_modes - 1)
    errs, check_time = timed(lambda: root_errors(spec, list(check)))
    ours = spec.omega[:n_fem]

    levels = []
    n_el, spent, prev, reason = first_elements, 0.0, None, ''
    while True:
        freqs, t = timed(lambda: fem(params, n_el, n_fem))
        spent += t
        change = np.max(np.abs(freqs / prev - 1)) if prev is not None else math.nan
        dev = np.abs(freqs / ours - 1)
        levels.append((n_el, t, spent, change, dev))
        if len(levels) >= 3 and change >= levels[-2][3]:
            reason = (f'stopped improving: the change from {levels[-2][0]} to {n_el} '
                      f'elements ({change:.1e}) is no smaller than the one before')
            break
        predicted = t * 8.0         # dense SVD: O(n^3)
        if spent + predicted > budget:
            reason = (f'time budget: {2 * n_el} elements would take about '
                      f'{predicted:.0f} s more (dense SVD, cost x8 per doubling) and the '
                      f'budget is {budget:g} s; the first {n_fem} were still improving '
                      f'(last change {change:.1e})')
            break
        prev, n_el = freqs, 2 * n_el
        if n_el > 1 << 14:
            reason = 'element cap'
            break
    best = min(levels, key=lambda lv: np.max(lv[4]))
    fem_time = levels[-1][2]

    summary = Table(['method', 'modes', 'time', 'accuracy reached (relative, omega)',
                     'time ratio (FE / ours)'])
    summary.add('ours: `solve_spectrum`', str(n_modes), Cell.time(ours_time),
                Cell.sci(float(np.max(errs)), ' (max over the modes checked, vs 50-digit '
                         'roots)'), Cell.ratio(1.0))
    summary.add('ours: `solve_spectrum`', str(n_fem), Cell.time(small_time),
                Cell.sci(float(np.max(errs[:n_fem]))), Cell.ratio(1.0))
    summary.add(f'finite elements, refined {first_elements} to {levels[-1][0]} elements',
                str(n_fem), Cell.time(fem_time, ' (all refinements)'),
                Cell.sci(float(np.max(best[4])), f' (max over the first {n_fem}, at '
                         f'{best[0]} elements; vs ours)'),
                Cell.ratio(fem_time / ours_time, f' (vs ours for {n_modes} modes)'))
    summary.add('finite elements, best level alone', str(n_fem), Cell.time(best[1]),
                Cell.sci(float(np.max(best[4]))),
                Cell.ratio(best[1] / small_time, f' (vs ours for {n_fem} modes)'))

    fe_table = Table(['elements', 'time', 'cumulative', f'max change of first {n_fem}',
                      '|FE / ours - 1|: max', 'mode 1', f'mode {n_fem}'])
    for n_el, t, cum, change, dev in levels:
        fe_table.add(str(n_el), Cell.time(t), Cell.time(cum), Cell.sci(change),
                     Cell.sci(float(np.max(dev))), Cell.sci(float(dev[0])),
                     Cell.sci(float(dev[-1])))
    fe_table.caption = 'Finite-element refinement (relative deviations from ours):'

    goals = []
    if not quick:
        goals.append(Goal(f'{n_modes} modes to {TARGET:g} relative', bool(np.max(errs) <= TARGET),
                          f'max estimated error {np.max(errs):.1e} over all {n_modes} modes '
                          f'(50-digit check); {fmt_worst(errs)}.'))
    notes = [
        f'Ours: median of {len(ours_times)} runs. Accuracy of ours: one Newton step on the '
        f'frequency condition in 50-digit arithmetic from each of the {len(errs)} roots '
        f'checked ({check_time:.1f} s). The FE deviations from ours fall by about 16x per '
        f'doubling (the h^4 rate of Hermite cubics) until a round-off floor, so they measure '
        f"the FE model's error: for mode 1 the floor (about eps x omega_max / omega_1 of "
        f'the SVD formulation) is reached early and the deviation then grows with the '
        f'element count.',
        f'FE refinement: {reason}.',
    ]
    return Section(NAME, TITLE, [summary, fe_table], goals, notes, time.perf_counter() - start)


def fmt_worst(errs):
    """Name the mode with the largest estimated error."""
    j = int(np.argmax(errs))
    return f'worst is mode {j + 1}'
