"""
The offline control study: closed-loop simulation, energy decay, disturbance rejection.

Builds on `beam_observer.core.control` (the LQR and the spillover check);
``beam-observer control --study`` and docs/control.md use it.
"""

from typing import Optional, Tuple

from beam_observer.core.control import (
    closed_loop_check, default_input_weights, DEFAULT_MODE_WEIGHTS, design_lqr, modal_energies)
import numpy as np


def simulate_closed_loop(plant, observer, K, n_steps, delay=1, disturbance=None,
                         limits=None, record: Optional[Tuple] = None):
    """
    Time-step plant, observer and controller (the classes, not the one-step map).

    Each step ``k``: ``y_k = plant.output()``; the observer folds it in and
    its estimate gives the command ``c_k = -K zbar_{k|k}`` (clipped to
    `limits`); the plant and the observer advance with the input ``u_k``
    (the command of step ``k - delay``, zero before the first, plus the
    disturbance at ``t_k``).

    Parameters
    ----------
    plant : ModalPlant
        The plant, at its initial state.
    observer : Observer
        At the plant's step.
    K : ndarray, shape (k + 1, 2N)
        The controller, ``c_k = -K zbar_{k|k}``.
    n_steps : int
        Steps to run.
    delay : int
        Samples ``d >= 0`` between the estimate and the plant applying its
        command (``u_k = c_{k-d}``; 1: the ROS loop).
    disturbance : callable, optional
        ``disturbance(t)`` -> input vector added to the command.
    limits : ndarray, optional
        ``|u_i| <= limits_i`` on the command plus disturbance (the plant clips).
    record : tuple of int, optional
        Plant mode indices (0-based) whose energies are recorded every step.

    Returns
    -------
    t : ndarray, shape (n_steps + 1,)
    energy : ndarray, shape (n_steps + 1,)
        ``sum_j E_j`` over the plant's modes.
    outputs : ndarray, shape (n_steps + 1, r)
        ``y`` (noise-free part unless the plant has noise).
    modes : ndarray, shape (n_steps + 1, len(record))
        The recorded modal energies (empty without `record`).
    clipped : int
        Steps at which the input was clipped.

    """
    from collections import deque
    m = observer.system.n_inputs
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0:
        raise ValueError(f'delay = {delay!r}: expected an integer >= 0 (samples)')
    line = deque(np.zeros(m) for _ in range(delay))    # c_{k-d} .. c_{k-1}
    record = () if record is None else tuple(record)
    t = np.empty(n_steps + 1)
    energy = np.empty(n_steps + 1)
    outs = np.empty((n_steps + 1, observer.system.n_outputs))
    modes = np.empty((n_steps + 1, len(record)))
    clipped = 0

    def total(cmd, time):
        nonlocal clipped
        u = cmd + (disturbance(time) if disturbance is not None else 0.0)
        if limits is not None and np.any(np.abs(u) > limits):
            clipped += 1
            u = np.clip(u, -limits, limits)
        return u

    for k in range(n_steps + 1):
        t[k] = plant.time
        energy[k] = 0.5 * plant.energy()
        if record:
            modes[k] = modal_energies(plant.xi, plant.eta, list(record))
        y = plant.output()
        outs[k] = y
        if k == n_steps:
            break
        observer.fold_in(y)
        c = -K @ observer.state
        if delay == 0:
            u = total(c, plant.time)
        else:
            u = total(line.popleft(), plant.time)
            line.append(c)
        observer.propagate(plant.dt, u)
        plant.step(u)
    return t, energy, outs, modes, clipped


# -- the offline study: energy decay and disturbance rejection (docs/control.md) ----------
def body_displacement(system, xi):
    """``w(l0) = sum_j W_j(l0) xi_j / omega_j`` (m), with ``W_j(l0) = b_j0`` (`B1` column 0)."""
    return np.dot(np.asarray(xi) / system.omega, system.b1[:, 0])


def _free_and_forced(plant_system, observer_system, gains, K, dt, limits, zeta, times,
                     sine, sine_seconds, record_modes, model_zeta=0.0):
    """
    One controller: free vibration (energies of `record_modes` at `times`) and the sine.

    `zeta`: the plant's damping; `model_zeta`: the observer model's
    (``beam.damping_ratio``; 0: the paper's lossless model).
    """
    from beam_observer.core.observer import Observer
    from beam_observer.core.plant import ModalPlant
    from beam_observer.core.projection import paper_start
    steps = int(round(max(times) / dt))
    plant = ModalPlant(plant_system, dt, paper_start(plant_system.omega), damping_ratio=zeta)
    obs = Observer(observer_system, gains, dt, damping_ratio=model_zeta)
    t, energy, _, modes, clipped = simulate_closed_loop(plant, obs, K, steps, limits=limits,
                                                        record=record_modes)
    at = [int(round(x / dt)) for x in times]
    free = {'energy_modes': [float(modes[i].sum()) for i in at],
            'energy_total': [float(energy[i]) for i in at], 'clipped_free': clipped,
            't': t, 'modes_energy': modes.sum(axis=1)}
    plant = ModalPlant(plant_system, dt, None, damping_ratio=zeta)
    obs = Observer(observer_system, gains, dt, damping_ratio=model_zeta)
    n = int(round(sine_seconds / dt))
    w = np.empty(n)
    command = np.zeros(observer_system.n_inputs)
    peak = np.zeros(observer_system.n_inputs)
    clipped = 0
    for k in range(n):
        w[k] = body_displacement(plant_system, plant.xi)
        obs.fold_in(plant.output())
        c = -K @ obs.state
        u = command.copy()
        u[sine.channel] += sine(plant.time)
        peak = np.maximum(peak, np.abs(command))
        if np.any(np.abs(u) > limits):
            clipped += 1
            u = np.clip(u, -limits, limits)
        obs.propagate(dt, u)
        plant.step(u)
        command = c
    free.update(rms=float(np.sqrt(np.mean(w ** 2))), peak_command=peak.tolist(),
                clipped_sine=clipped, w=w)
    return free


def control_study(settings, modes=(6, 16, 40), plant_modes=100, mode_weights=None,
                  input_weights=None, damping_ratio=0.0, times=(0.0, 1.0, 2.0),
                  sine_seconds=10.0, record_modes=(0, 1, 2, 3)):
    """
    Energy-decay and disturbance-rejection table, open vs closed loop, per ``N``.

    Free vibration from the paper's start (`beam_observer.core.projection.paper_start`
    on every plant mode, the observer at zero): the energy of plant modes
    `record_modes` (default 1-4) at `times`.  Forced: ``plant.input`` (the
    default 2 Hz, 1 N sine on the body force) from rest, RMS of the body
    displacement ``w(l0)`` over `sine_seconds`.  Open loop: ``K = 0``.  The
    loop is `simulate_closed_loop` (the classes, one-sample delay, inputs
    clipped at ``plant.input_limits``), the prediction `closed_loop_check`.

    Parameters
    ----------
    settings : Settings
        The beam, ``observer.gains``, ``observer.rate``, ``plant.input*``.
    modes : sequence of int
        Observer sizes ``N``.
    plant_modes : int
        ``NP``.
    mode_weights, input_weights
        As `design_lqr`; default `DEFAULT_MODE_WEIGHTS` and
        `default_input_weights` at the plant's limits.
    damping_ratio : float
        The plant's ``zeta``.
    times : sequence of float
        s, where the free energies are reported.
    sine_seconds : float
        s, length of the forced run.
    record_modes : sequence of int
        0-based plant modes whose energy is summed.

    Returns
    -------
    list of dict
        One row per ``N``: ``modes``, the check (``abscissa``, ``growing``,
        ``destabilised``, ``rates``: the closed-loop rates of the recorded
        modes), ``open``/``closed`` (``energy_modes`` at `times`, ``rms``,
        ``peak_command``, clipped counts, the time series), ``K``.

    """
    from beam_observer.core.plant import input_vector  # noqa: F401 (the plant's own signal)
    dt = 1.0 / settings['observer.rate']
    limits = settings.input_limits()
    plant_system = settings.plant_system(plant_modes)
    sine = settings.input_signal()
    mw = DEFAULT_MODE_WEIGHTS if mode_weights is None else mode_weights
    iw = default_input_weights(plant_system.n_inputs, limits.tolist()) \
        if input_weights is None else input_weights
    rows = []
    for n in modes:
        observer_system = settings.system(n)
        k = design_lqr(observer_system, dt, mw, iw)
        report = closed_loop_check(observer_system, plant_system, settings.gains, k, dt,
                                   damping_ratio=damping_ratio)
        own = [v for v in report.per_mode if v.participation == 1.0
               and v.closed_loop_rate >= report.spectral_abscissa - 1e-12]
        row = {'modes': n, 'plant_modes': plant_modes, 'dt': dt, 'zeta': damping_ratio,
               'abscissa': report.spectral_abscissa, 'stable': report.stable,
               'fastest': own[0].mode if own else None,
               'growing': report.growing, 'destabilised': report.modes_with('destabilised'),
               'rates': [report.per_mode[j].closed_loop_rate for j in record_modes], 'K': k,
               'report': report}
        for label, gain in (('open', np.zeros_like(k)), ('closed', k)):
            row[label] = _free_and_forced(plant_system, observer_system, settings.gains, gain,
                                          dt, limits, damping_ratio, times, sine,
                                          sine_seconds, record_modes)
        rows.append(row)
    return rows


def study_table(rows, times=(0.0, 1.0, 2.0)):
    """
    Format `control_study` rows as the energy-decay table (Markdown lines).

    Columns: ``N``, the check (spectral abscissa, growing plant modes, the
    smallest damping ratio that stops the growth when present in the row),
    the energy of plant modes 1-4 at `times` open and closed, the decay
    factor at the last time, the RMS body displacement under the sine open
    and closed and their ratio, the peak commands.
    """
    head = ('| N | zeta | abscissa 1/s | growing modes | zeta_min | '
            + ' | '.join(f'E1-4 open {t:g} s' for t in times) + ' | '
            + ' | '.join(f'E1-4 closed {t:g} s' for t in times)
            + ' | fall | RMS w(l0) open (m) | closed (m) | ratio | peak command (N, N m) |')
    lines = [head, '|' + '---|' * (head.count('|') - 1)]
    for r in rows:
        o, c = r['open'], r['closed']
        growing = r['growing']
        grow_text = f'{len(growing)} (fastest: mode_{r["fastest"]})' if growing and \
            r.get('fastest') else str(len(growing))
        zmin = r.get('zeta_min')
        ztext = '-' if zmin is None else f'{zmin:.2g}'
        lines.append(
            f'| {r["modes"]} | {r["zeta"]:g} | {r["abscissa"]:.4g} | {grow_text} | {ztext} | '
            + ' | '.join(f'{x:.3g}' for x in o['energy_modes']) + ' | '
            + ' | '.join(f'{x:.3g}' for x in c['energy_modes'])
            + f' | {c["energy_modes"][0] / c["energy_modes"][-1]:.3g}x'
            + f' | {o["rms"]:.3g} | {c["rms"]:.3g} | {o["rms"] / c["rms"]:.3g}x | '
            + ', '.join(f'{x:.3g}' for x in c['peak_command']) + ' |')
    return lines


def plot_control_study(path, rows, title=''):
    """
    Plot `control_study` rows: modes 1-4 energy against time, the body under the sine.

    Left: ``E_1 + .. + E_4`` (J, log) open (dashed) and closed (solid) per
    ``N``.  Right: ``w(l0)`` (mm) under the sine, open and closed, for each ``N``.
    """
    from beam_observer.studies.figures import pyplot, save
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.6))
    for i, r in enumerate(rows):
        color = f'C{i}'
        for label, style in (('open', '--'), ('closed', '-')):
            d = r[label]
            if label == 'open' and i > 0:
                continue
            ax1.semilogy(d['t'], d['modes_energy'], style, color='k' if label == 'open' else
                         color, label='open loop' if label == 'open' else f'closed, N = '
                         f'{r["modes"]}')
            ts = np.arange(d['w'].size) * r['dt']
            if label == 'open' or d['rms'] < r['open']['rms']:
                ax2.plot(ts, 1e3 * d['w'], style, color='k' if label == 'open' else color,
                         lw=0.8, label='open loop' if label == 'open' else
                         f'closed, N = {r["modes"]} (RMS / {r["open"]["rms"] / d["rms"]:.3g})')
    ax1.set_xlabel('t (s)')
    ax1.set_ylabel('energy of plant modes 1-4 (J)')
    ax1.set_title('free vibration from the paper start')
    ax1.grid(True, which='both', alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.set_xlabel('t (s)')
    ax2.set_ylabel('body displacement w(l0) (mm)')
    ax2.set_title('sine on the body force (a loop worse than open is left out)')
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.suptitle(title)
    save(fig, path)


def plot_long_run(path, settings, modes=16, plant_modes=100, zetas=(0.0, 0.002), seconds=60.0,
                  mode_weights=None, input_weights=None):
    """
    Plot a long free run: energy of plant modes 1-4 and of the modes beyond ``N``.

    One closed loop per damping ratio in `zetas` (default design unless
    weights are given), from the paper's start; the spillover growth on the
    lossless plant shows in the modes beyond ``N``.

    Returns
    -------
    dict
        Per zeta: ``t``, ``low`` (modes 1-4) and ``high`` (modes ``> N``), J.

    """
    from beam_observer.studies.figures import pyplot, save
    from beam_observer.core.observer import Observer
    from beam_observer.core.plant import ModalPlant
    from beam_observer.core.projection import paper_start
    dt = 1.0 / settings['observer.rate']
    plant_system = settings.plant_system(plant_modes)
    observer_system = settings.system(modes)
    limits = settings.input_limits()
    iw = default_input_weights(plant_system.n_inputs, limits.tolist()) \
        if input_weights is None else input_weights
    k = design_lqr(observer_system, dt, DEFAULT_MODE_WEIGHTS if mode_weights is None
                   else mode_weights, iw)
    out = {}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.6))
    every = max(1, int(round(0.01 / dt)))
    for i, zeta in enumerate(zetas):
        plant = ModalPlant(plant_system, dt, paper_start(plant_system.omega),
                           damping_ratio=zeta)
        t, _, _, energies, _ = simulate_closed_loop(
            plant, Observer(observer_system, settings.gains, dt), k,
            int(round(seconds / dt)), limits=limits, record=range(plant_modes))
        low, high = energies[:, :4].sum(axis=1), energies[:, modes:].sum(axis=1)
        out[zeta] = {'t': t, 'low': low, 'high': high}
        ax.semilogy(t[::every], low[::every], '-', color=f'C{i}',
                    label=f'modes 1-4, zeta = {zeta:g}')
        ax.semilogy(t[::every], high[::every], '--', color=f'C{i}',
                    label=f'modes {modes + 1}-{plant_modes}, zeta = {zeta:g}')
    ax.set_xlabel('t (s)')
    ax.set_ylabel('energy (J)')
    ax.set_title(f'closed loop, N = {modes}, {plant_modes}-mode plant: spillover')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path)
    return out
