"""
Row 2: offline ``||e_40(t)||^2`` on ``[0, 60]`` s at 1 ms output, exact vs ``solve_ivp``.

The paper's experiment: ``N = 40``, ``Delta_j(0) = delta_j(0) = 1 / (j
omega_j)``, ``gamma_s = 6`` on every output, the continuous error system
``e' = (A - F C) e``.

- ours: `beam_observer.studies.analysis.exact_error` as shipped: the closed
  form ``V exp(Lambda t_k) V^-1 e(0)`` at every output time, from eigenvalues
  polished on the ``r x r`` secular determinant (``method='auto'``, which
  resolves to ``modal`` here; the run reports which was used);
- ours before: the same function with ``method='expm'`` (``expm((A - F C)
  h)`` once, then one ``2N x 2N`` product per output step), shown for
  comparison;
- baselines: scipy's Radau and BDF (the steppers ``solve_ivp(method=...)``
  runs) with ``rtol = 1e-8``, the exact constant Jacobian, and output at
  every 1 ms point from their dense output, as ``solve_ivp(t_eval=...)``
  does.  They are driven step by step, exactly as ``solve_ivp`` drives
  them, so that a run can stop at a time budget and keep what it computed.

The reference: ``e(t) = V exp(Lambda t) V^-1 e(0)`` from the
eigendecomposition of ``A - F C`` in 30-digit arithmetic (mpmath), with
``A - F C`` formed in that arithmetic from the model data (``omega``,
``C1``, ``gamma`` as stored in double precision).  It is independent of
every method timed (mpmath's own dense eigensolver, no secular equation,
no time stepping, no double-precision rounding), and its own consistency
is reported (the imaginary part of ``e(t)``, which is zero in exact
arithmetic).
"""

import math
import time

from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system
from beam_observer.core.paper import PAPER_GAMMA, paper_initial_error
from beam_observer.studies.analysis import exact_error
from harness import Cell, Goal, Section, Table, timed
import mpmath
import numpy as np
from scipy.integrate import BDF, Radau

NAME = 'offline_error'
TITLE = '2. Offline ||e_40(t)||^2 on [0, 60] s at 1 ms output'
DT = 1e-3
GAIN = PAPER_GAMMA
RTOL = 1e-8
SOLVERS = {'Radau': Radau, 'BDF': BDF}
# Relative resolution of the comparison: the reference is rounded to double.
RESOLUTION = 2.0 ** -53


def generator_mp(system, gains, from_double=False):
    """
    Return ``A - F C`` as an mpmath matrix at the current precision.

    Parameters
    ----------
    system : ModalSystem
        The model; ``omega`` and ``C1`` are taken as exact.
    gains : sequence of float
        ``gamma_s``.
    from_double : bool
        If true, convert ``system.error_generator(gains)`` (formed in double
        precision) instead of forming the matrix in mpmath.

    """
    n = system.n_modes
    if from_double:
        return mpmath.matrix(system.error_generator(gains).tolist())
    omega = [mpmath.mpf(float(w)) for w in system.omega]
    c1 = [[mpmath.mpf(float(v)) for v in row] for row in system.c1]
    gam = [mpmath.mpf(float(g)) for g in gains]
    g = mpmath.zeros(2 * n, 2 * n)
    for i in range(n):
        g[i, n + i] = omega[i]
        g[n + i, i] = -omega[i]
        for j in range(i, n):
            v = -mpmath.fsum(gam[s] * c1[s][i] * c1[s][j] for s in range(len(gam)))
            g[i, j] = g[j, i] = v
    return g


def reference_norms(system, gains, e0, times, dps=30, from_double=False):
    """
    Return ``||e(t)||^2`` at `times` from an extended-precision eigendecomposition.

    Parameters
    ----------
    system : ModalSystem
        The model.
    gains : sequence of float
        ``gamma_s``.
    e0 : ndarray, shape (2N,)
        ``e(0)``.
    times : sequence of float
        Output times (s).
    dps : int
        Decimal digits of the arithmetic.
    from_double : bool
        See `generator_mp`.

    Returns
    -------
    norms : ndarray
        ``||e(t)||^2`` at `times`.
    consistency : float
        ``max_t max_i |Im e_i(t)| / ||e(t)||`` (zero in exact arithmetic).
    eigenpairs : (ndarray, ndarray)
        The eigenvalues and eigenvectors, rounded to double precision.

    """
    with mpmath.workdps(dps):
        values, vectors = mpmath.eig(generator_mp(system, gains, from_double))
        coef = mpmath.lu_solve(vectors, mpmath.matrix([float(v) for v in e0]))
        norms, worst = [], 0.0
        for t in times:
            tt = mpmath.mpf(float(t))
            e = vectors * mpmath.matrix([coef[i] * mpmath.exp(values[i] * tt)
                                         for i in range(len(values))])
            norm = mpmath.fsum(mpmath.re(v) ** 2 for v in e)
            worst = max(worst, float(max(abs(mpmath.im(v)) for v in e) / mpmath.sqrt(norm)))
            norms.append(float(norm))
        lam = np.array([complex(v) for v in values])
        vec = np.array([[complex(vectors[i, j]) for j in range(vectors.cols)]
                        for i in range(vectors.rows)])
    return np.array(norms), worst, (lam, vec)


def eigenpair_norms(eigenpairs, e0, times):
    """
    Return ``||e(t)||^2`` from given eigenpairs, evaluated in double precision.

    Parameters
    ----------
    eigenpairs : (ndarray, ndarray)
        Eigenvalues and eigenvectors of ``A - F C``.
    e0 : ndarray, shape (2N,)
        ``e(0)``.
    times : sequence of float
        Output times (s).

    """
    lam, vec = eigenpairs
    coef = np.linalg.solve(vec, e0.astype(complex))
    return np.array([float(np.sum((vec @ (np.exp(lam * t) * coef)).real ** 2))
                     for t in times])


def exact_norms(system, gains, e0, n_steps, method='auto', info=None):
    """
    Return ``||e(t_k)||^2`` for ``k = 0..n_steps`` (steps of ``DT``) with `exact_error`.

    `system`, `gains`, `e0` as for `reference_norms`; `method` (``auto``
    is what ships) and `info` (receives the method used) are passed on.

    """
    return np.sum(exact_error(system, gains, e0, DT, n_steps, method=method, info=info) ** 2,
                  axis=1)


def solver_norms(method, gen, e0, n_steps, atol, budget):
    """
    Integrate ``e' = G e`` with a scipy stepper; output ``||e||^2`` every ``DT``.

    Stops after `budget` seconds of wall time; the points not reached are NaN.

    Parameters
    ----------
    method : {'Radau', 'BDF'}
        The stepper.
    gen : ndarray, shape (2N, 2N)
        ``G = A - F C`` (also the Jacobian).
    e0 : ndarray, shape (2N,)
        ``e(0)``.
    n_steps : int
        Output steps of ``DT``.
    atol : float
        Absolute tolerance.
    budget : float
        Wall-time budget (s).

    Returns
    -------
    norms : ndarray, shape (n_steps + 1,)
    seconds : float
        Wall time used.
    stats : dict
        ``steps``, ``nfev``, ``nlu`` and ``status``.

    """
    t_eval = np.arange(n_steps + 1) * DT
    norms = np.full(n_steps + 1, np.nan)
    start = time.perf_counter()
    solver = SOLVERS[method](lambda t, z: gen @ z, 0.0, e0, t_eval[-1], rtol=RTOL,
                             atol=atol, jac=gen)
    norms[0] = e0 @ e0
    done, steps = 1, 0
    while solver.status == 'running':
        solver.step()
        steps += 1
        if solver.status == 'failed':
            break
        upto = int(np.searchsorted(t_eval, solver.t, side='right'))
        if upto > done:
            values = solver.dense_output()(t_eval[done:upto])
            norms[done:upto] = np.sum(values ** 2, axis=0)
            done = upto
        if time.perf_counter() - start > budget:
            break
    seconds = time.perf_counter() - start
    return norms, seconds, {'steps': steps, 'nfev': solver.nfev, 'nlu': solver.nlu,
                            'status': solver.status}


def run(quick=False):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        ``N = 6`` on ``[0, 1]`` s with small budgets (the smoke test), no verdicts.

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    n_modes = 6 if quick else 40
    t_end = 1.0 if quick else 60.0
    budget = 1.0 if quick else 30.0
    ref_times = (0.1, 0.3, 1.0) if quick else (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 60.0)
    system = build_system(BeamParameters(), n_modes)
    gains = [GAIN] * system.n_outputs
    e0 = paper_initial_error(system)
    gen = system.error_generator(gains)
    n_steps = int(round(t_end / DT))
    idx = [int(round(t / DT)) for t in ref_times]

    ref, consistency, pairs = reference_norms(system, gains, e0, ref_times,
                                              dps=20 if quick else 30)
    ref_seconds = time.perf_counter() - start
    atols = {'scaled': RTOL * float(np.max(np.abs(e0))),
             'componentwise': RTOL * float(np.min(np.abs(e0)))}

    def rel_err(norms):
        return np.abs(norms[idx] - ref) / ref

    def floored(err):
        # The reference is rounded to double: an error of 0 means within half an ulp.
        return np.maximum(err, RESOLUTION)

    # Both exact methods are timed at the same moments (first one, then the other,
    # alternately): before the baselines and after each of them.
    exact_times, stepped_times = [], []
    used = {}

    def time_both(modal_first):
        # Touch as much fresh memory as one run allocates, so that neither method
        # pays for the first touch after a baseline (up to ~60 ms on this machine).
        np.sum(np.ones((n_steps + 1, e0.size)) ** 2, axis=1)
        got = {}
        for method in ('auto', 'expm') if modal_first else ('expm', 'auto'):
            got[method] = timed(lambda m=method: exact_norms(
                system, gains, e0, n_steps, m, used if m == 'auto' else None))
        exact_times.append(got['auto'][1])
        stepped_times.append(got['expm'][1])
        return got['auto'][0], got['expm'][0]

    exact, stepped = time_both(True)
    exact_err = rel_err(exact)
    runs = []
    for label, atol in atols.items():
        for method in SOLVERS:
            norms, seconds, stats = solver_norms(method, gen, e0, n_steps, atol, budget)
            reached = int(np.max(np.nonzero(np.isfinite(norms))[0]))
            runs.append((method, label, atol, norms, seconds, stats, reached))
            time_both(len(runs) % 2 == 0)
    exact_seconds = float(np.median(exact_times))
    stepped_seconds = float(np.median(stepped_times))
    stepped_err = rel_err(stepped)

    table = Table(['method', 'horizon computed', 'wall time', 'exact on the same horizon',
                   'time ratio (baseline / exact)', 'common check time',
                   'rel. error of ||e||^2: baseline', 'rel. error: exact',
                   'exact more accurate by'])
    table.add(f'exact (ours), `exact_error` ({used["method"]})', f'[0, {t_end:g}] s',
              Cell.time(exact_seconds), Cell.time(exact_seconds), Cell.ratio(1.0),
              f'{ref_times[-1]:g} s', Cell.sci(exact_err[-1]), Cell.sci(exact_err[-1]), '')
    table.add("exact before: `exact_error(method='expm')`, expm once then products",
              f'[0, {t_end:g}] s', Cell.time(stepped_seconds), Cell.time(exact_seconds),
              Cell.ratio(stepped_seconds / exact_seconds), f'{ref_times[-1]:g} s',
              Cell.sci(stepped_err[-1]), Cell.sci(exact_err[-1]),
              Cell.ratio(stepped_err[-1] / floored(exact_err[-1])))
    goals_ok = []
    details = []
    for method, label, atol, norms, seconds, stats, reached in runs:
        horizon = reached * DT
        window_steps = reached
        t_ex = float(np.median([timed(lambda: exact_norms(system, gains, e0, window_steps))[1]
                                for _ in range(3)]))
        common = [i for i, k in enumerate(idx) if k <= reached]
        i_c = common[-1] if common else None
        err_b = rel_err(np.where(np.isfinite(norms), norms, np.inf))
        ratio = seconds / t_ex
        better = err_b[i_c] / floored(exact_err[i_c]) if i_c is not None else math.nan
        cut = '' if reached == n_steps else ' (budget reached)'
        table.add(f'{method}, atol = {atol:.1e} ({label})', f'[0, {horizon:g}] s{cut}',
                  Cell.time(seconds), Cell.time(t_ex), Cell.ratio(ratio),
                  f'{ref_times[i_c]:g} s' if i_c is not None else 'none',
                  Cell.sci(err_b[i_c] if i_c is not None else math.nan),
                  Cell.sci(exact_err[i_c] if i_c is not None else math.nan),
                  Cell.ratio(better))
        goals_ok.append((ratio >= 100 and better > 1, method, label, ratio, better))
        details.append(f'{method} ({label} atol): {stats["steps"]} steps, {stats["nfev"]} '
                       f'f-evaluations, {stats["nlu"]} LU factorisations over [0, '
                       f'{horizon:g}] s')

    err_table = Table(['t (s)'] + [f'{t:g}' for t in ref_times])
    err_table.add('reference ||e||^2', *[Cell.sci(v) for v in ref])
    err_table.add('exact: rel. error', *[Cell.sci(v) for v in exact_err])
    err_table.add("exact before (method='expm'): rel. error",
                  *[Cell.sci(v) for v in stepped_err])
    for method, label, _, norms, _, _, _ in runs:
        err = rel_err(norms)
        err_table.add(f'{method} ({label}): rel. error',
                      *[Cell.sci(v) if np.isfinite(v) else Cell('not reached') for v in err])
    err_table.caption = 'Relative error of ||e(t)||^2 against the reference, at the check times:'

    notes = [
        f'N = {n_modes}, gamma_s = {GAIN:g}, output every {DT * 1e3:g} ms, rtol = {RTOL:g}. '
        f'Two absolute tolerances: "scaled" = rtol x max |e(0)|, the error held to 1e-8 of '
        f'the size of e; "componentwise" = rtol x min |e(0)|, every component of e(0) held '
        f'to 1e-8 of itself (the high modes start at 1 / (N omega_N)). Each baseline gets '
        f'a wall-time budget of {budget:g} s; where it stops early, the time ratio is taken '
        f'on the horizon it reached (exact timed on that horizon too), because the solvers '
        f'get cheaper per simulated second as the components decay below atol, so '
        f'extrapolating their early cost would flatter us. Exact and exact before: median '
        f'of {len(exact_times)} runs each, interleaved with the baselines (each time both, '
        'in alternating order, after touching as much fresh memory as one run allocates: '
        'otherwise whichever runs first after a baseline pays some 60 ms for first '
        'touching its 38 MB of output).',
        f'Reference: eigendecomposition of A - FC in {20 if quick else 30}-digit mpmath '
        f'arithmetic ({ref_seconds:.0f} s); consistency max |Im e| / ||e|| = '
        f'{consistency:.1e}.',
        '\n'.join(f'- {d}' for d in details),
        f'Exact (ours): `exact_error` used the {used["method"]} method'
        + (f' ({used["reason"]})' if used['reason'] else '')
        + f'; largest eigenvalue condition number {used["condition"]:.3f}. It evaluates '
        'e(t_k) = V exp(Lambda t_k) V^-1 e(0) directly at every output time, with the '
        'eigenvalues polished by Newton on the 5 x 5 secular determinant (so the small '
        'dampings keep their relative accuracy), eigenvectors from its null vectors and '
        'V^-1 from the left eigenvectors J v; nothing accumulates over the 60 000 steps.',
        "Exact before (method='expm', the fallback for ill-conditioned modes): expm of the "
        'stiff A - FC (norm of (A - FC) h about 1e6 at N = 40) carries a relative error of '
        'order eps x ||(A - FC) h|| into every step, which the 60 000 steps accumulate.',
        'The ceiling of double precision: e(t) = V exp(Lambda t) V^-1 e(0) evaluated in '
        'double precision with the reference eigenpairs rounded to double has a relative '
        'error of at most '
        f'{np.max(np.abs(eigenpair_norms(pairs, e0, ref_times) - ref) / ref):.1e} over the '
        f'check times; the shipped method reaches {np.max(exact_err):.1e}. An error shown '
        'as 0 means agreement with the reference rounded to double; the "more accurate by" '
        f'ratios then use {RESOLUTION:.1e} (half an ulp) in its place.',
    ]
    if not quick:
        ref_d, _, _ = reference_norms(system, gains, e0, ref_times, dps=30, from_double=True)
        notes.append(
            'Conditioning: the same reference with A - FC formed in double precision (as '
            'the solvers and the expm method form it) differs from the one above by at most '
            f'{np.max(np.abs(ref_d - ref) / ref):.1e} (relative, over the check times). '
            'The modal method works from omega and Gamma^1/2 C1 (the dense matrix gives '
            "only Newton's starting points), so that rounding does not reach it."),
    goals = []
    if not quick:
        met = all(ok for ok, *_ in goals_ok)
        goals.append(Goal(
            'at least 100x faster than solve_ivp (Radau and BDF, rtol 1e-8) and more accurate',
            met, '; '.join(f'{m} ({lbl}): {r:.0f}x faster, error ratio {b:.2g}'
                           for _, m, lbl, r, b in goals_ok) + '.'))
    return Section(NAME, TITLE, [table, err_table], goals, notes, time.perf_counter() - start)
