"""
Checks of the paper's assumptions and of the sampling, as a report object.

- Assumption 1: ``0 < omega_1 < omega_2 < ...`` (distinct, positive).
- Assumption 4: every mode is seen by some output, ``c_sj != 0``.  Modes no
  output sees are named (with ``l0 = l/2`` every even mode has
  ``W_j(l0) = 0``).
- Gains: ``gamma_s > 0``, one per output (Theorem 1 needs them positive).
- Transducer placement: sensors and patches inside ``(0, l)`` and away from
  ``0, l0, l`` (checked by `BeamParameters.validate`).
- Sampling (``method: sampled``): the map ``exp(A h)`` must not merge
  modes: ``sin(omega_j h) != 0`` and no two ``exp(+-i omega_j h)`` equal.
"""

from dataclasses import dataclass, field

from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import validate_gains
import numpy as np

# A coefficient |c_sj| below this fraction of its scale counts as zero.
INVISIBLE = 1e-8
# ... and below this one as weak (a warning, convergence is slow).
WEAK = 1e-4
# Angles (rad) closer than this count as coincident in the sampling check ...
ANGLE_TOLERANCE = 1e-6
# ... and closer than this as nearly so: those modes converge, but slowly (at
# 2.5e-4 rad from pi, mode 48 of the default beam at h = 1 ms decays at 1.3e-4 1/s).
NEAR_ANGLE = 1e-3

OK, WARN, ERROR = 'ok', 'warn', 'error'


@dataclass(frozen=True)
class Check:
    """One named check: ``name``, ``level`` (ok / warn / error), ``message``, ``modes``."""

    name: str
    level: str
    message: str
    modes: tuple = ()

    def as_dict(self):
        """JSON-friendly form."""
        return {'name': self.name, 'level': self.level, 'message': self.message,
                'modes': list(self.modes)}


@dataclass
class CheckReport:
    """The list of checks with convenience accessors."""

    checks: list = field(default_factory=list)

    @property
    def ok(self):
        """Tell whether no check is an error."""
        return all(c.level != ERROR for c in self.checks)

    def __getitem__(self, name):
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def errors(self):
        """Return the checks at level error."""
        return [c for c in self.checks if c.level == ERROR]

    def as_dicts(self):
        """JSON-friendly list."""
        return [c.as_dict() for c in self.checks]

    def to_text(self):
        """Multi-line human-readable block, one line per check."""
        width = max(len(c.name) for c in self.checks) if self.checks else 0
        return '\n'.join(f'[{c.level.upper():5s}] {c.name:{width}s}  {c.message}'
                         for c in self.checks)


def _mode_list(modes, limit=12):
    shown = ', '.join(str(m) for m in modes[:limit])
    return shown + (f', ... ({len(modes)} in all)' if len(modes) > limit else '')


def visibility(system):
    """
    Relative size of each ``|c_sj|``, shape (r, N).

    Each coefficient is divided by the natural scale of its row for mode j:
    ``sqrt(2 / (rho l))`` (the amplitude of an energy-normalised bare mode)
    for the displacement row, times ``mu_j^2`` for curvature rows, and by
    ``omega_j`` more under ``output_model: physical``.  Without a beam the
    scale is the largest coefficient of the column.
    """
    c = np.abs(system.c1)
    spec = system.spectrum
    if spec is None:
        return c / np.maximum(c.max(axis=0, keepdims=True), np.finfo(float).tiny)
    p = spec.params
    amp = np.sqrt(2.0 / (p.linear_density * p.length)) * np.ones(system.n_modes)
    scale = np.vstack([amp] + [amp * spec.mu[:system.n_modes] ** 2] * (system.n_outputs - 1))
    if system.output_model == 'physical':
        scale = scale / system.omega[None, :]
    return c / scale


def check_system(system, gains=None, dt=None):
    """
    Run every check and return a `CheckReport`.

    Parameters
    ----------
    system : ModalSystem
        The system to check.
    gains : sequence of float, optional
        ``gamma_s``; checked when given.
    dt : float, optional
        Sampling step ``h`` (s) of ``method: sampled``; checked when given.

    """
    report = CheckReport()
    add = report.checks.append
    omega = system.omega
    gaps = np.diff(omega)
    if np.all(omega > 0) and np.all(gaps > 1e-12 * omega[1:]):
        add(Check('assumption_1', OK, f'{omega.size} distinct positive frequencies, '
                  f'{omega[0]:.6g} to {omega[-1]:.6g} rad/s'))
    else:
        bad = tuple(int(j) + 2 for j in np.flatnonzero(gaps <= 1e-12 * omega[1:]))
        add(Check('assumption_1', ERROR, 'frequencies not distinct and positive at modes '
                  + _mode_list(bad), bad))

    vis = visibility(system).max(axis=0)
    unseen = tuple(int(j) + 1 for j in np.flatnonzero(vis < INVISIBLE))
    weak = tuple(int(j) + 1 for j in np.flatnonzero((vis >= INVISIBLE) & (vis < WEAK)))
    if unseen:
        add(Check('assumption_4', ERROR, 'modes no output sees (c_sj = 0 for every s): '
                  + _mode_list(unseen), unseen))
    else:
        add(Check('assumption_4', OK, f'every mode 1..{omega.size} is seen by some output'))
    if weak:
        add(Check('weak_modes', WARN, f'modes seen only weakly (|c_sj| < {WEAK:g} of scale), '
                  'slow convergence: ' + _mode_list(weak), weak))

    if gains is not None:
        try:
            gamma = validate_gains(gains, system.n_outputs)
            add(Check('gains', OK, 'gamma = ' + ', '.join(f'{g:g}' for g in gamma)))
        except ParameterError as err:
            add(Check('gains', ERROR, str(err)))

    add(Check('placement', OK, 'sensors and patches inside (0, l), off 0, l0, l'
              if system.spectrum is not None else 'no beam geometry given'))

    if dt is not None:
        add(sampling_check(omega, dt))
    return report


def sampling_check(omega, dt):
    """
    Check that sampling with step `dt` keeps the modes apart.

    ``exp(A h)`` has eigenvalues ``exp(+-i omega_j h)``; the sampled observer
    converges only if they are distinct and not real (``sin(omega_j h) !=
    0``).  Modes above the Nyquist frequency ``pi / h`` are allowed (the
    model is exact) but reported.

    Returns
    -------
    Check
        Named ``sampling``.

    """
    theta = np.mod(np.asarray(omega) * dt, 2 * np.pi)
    # Represent exp(+-i theta) by the angle folded into [0, pi].
    folded = np.where(theta > np.pi, 2 * np.pi - theta, theta)
    edge = np.minimum(folded, np.pi - folded)
    order = np.argsort(folded)
    gaps = np.diff(folded[order])

    def findings(tol):
        real = tuple(int(j) + 1 for j in np.flatnonzero(edge < tol))
        pairs = tuple((int(order[i]) + 1, int(order[i + 1]) + 1)
                      for i in np.flatnonzero(gaps < tol))
        problems = []
        if real:
            problems.append('sin(omega_j h) ~ 0 for modes ' + _mode_list(real))
        if pairs:
            problems.append('modes aliased onto each other: '
                            + ', '.join(f'{a}~{b}' for a, b in pairs[:8]))
        return problems, tuple(sorted(set(real) | {m for pair in pairs for m in pair}))

    problems, modes = findings(ANGLE_TOLERANCE)
    if problems:
        return Check('sampling', WARN, f'h = {dt:g} s is pathological: ' + '; '.join(problems)
                     + ' (these modes do not converge)', modes)
    problems, modes = findings(NEAR_ANGLE)
    if problems:
        return Check('sampling', WARN, f'h = {dt:g} s is nearly pathological (within '
                     f'{NEAR_ANGLE:g} rad): ' + '; '.join(problems)
                     + ' (these modes converge slowly)', modes)
    above = int(np.sum(np.asarray(omega) * dt > np.pi))
    note = f'; {above} modes above Nyquist (pi/h)' if above else ''
    return Check('sampling', OK, f'h = {dt:g} s keeps all {len(theta)} modes distinct{note}')
