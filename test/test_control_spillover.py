"""
The closed-loop check on the 100-mode plant (issue 14), each finding confirmed by simulation.

The simulations step the plant, observer and controller classes
(`simulate_closed_loop`), not the check's one-step map; the finite-element
plant is an independent beam.
"""

import dataclasses

from beam_observer.model.control import (
    closed_loop_check, control_study, default_input_weights, DEFAULT_MODE_WEIGHTS, design_lqr,
    minimum_damping, simulate_closed_loop)
from beam_observer.model.fem import build_fem_system
from beam_observer.model.observer import Observer
from beam_observer.model.plant import ModalPlant
from beam_observer.model.spillover import paper_start
from beam_observer.settings import Settings
import numpy as np
import pytest

ST = Settings()
DT = 1.0 / ST['observer.rate']
PLANT = ST.plant_system(100)


def default_design(n, settings=ST):
    return design_lqr(settings.system(n), DT, DEFAULT_MODE_WEIGHTS, default_input_weights())


def late_rate(series, t, start):
    """Energy growth rate / 2 (an amplitude rate, 1/s) of `series` from `start` s to the end."""
    i = int(np.searchsorted(t, start))
    return np.log(series[-1] / series[i]) / (t[-1] - t[i]) / 2


def test_check_catches_a_destabilising_design_n6():
    """The default weights on a 6-mode observer against 100 plant modes: refused, and it is."""
    k = default_design(6)
    report = closed_loop_check(ST.system(6), PLANT, ST.gains, k, DT, damping_ratio=0.002)
    assert not report.stable and report.spectral_abscissa > 10
    assert report.growing and report.modes_with('destabilised')
    plant = ModalPlant(PLANT, DT, paper_start(PLANT.omega), damping_ratio=0.002)
    t, energy, _, _, _ = simulate_closed_loop(plant, Observer(ST.system(6), ST.gains, DT), k,
                                              400)
    assert energy[-1] > 1e3 * energy[0]
    assert late_rate(energy, t, 0.2) == pytest.approx(report.spectral_abscissa, rel=0.02)


def test_default_n16_on_the_lossless_beam_grows_at_the_checked_rate():
    """
    Lossless 100-mode beam: spillover through the aliased samples makes residual modes grow.

    The check's fastest growth (0.1346 1/s, mode 31's own eigenvalue) is what
    a 60 s run shows in mode 31's energy, although the energy of modes 1-4
    falls more than 100x within 2 s.
    """
    k = default_design(16)
    report = closed_loop_check(ST.system(16), PLANT, ST.gains, k, DT)
    assert not report.stable
    assert 0.1 < report.spectral_abscissa < 0.2
    own = [v for v in report.per_mode
           if v.closed_loop_rate >= report.spectral_abscissa - 1e-12 and v.participation == 1]
    assert [v.mode for v in own] == [31]
    assert all(v.verdict == 'damped' for v in report.per_mode[:2])
    assert 'UNSTABLE, 46 modes grow, fastest mode_31 at +0.1346 1/s' in report.one_line()
    plant = ModalPlant(PLANT, DT, paper_start(PLANT.omega))
    t, energy, _, modes, _ = simulate_closed_loop(
        plant, Observer(ST.system(16), ST.gains, DT), k, 60000, record=(0, 1, 2, 3, 30))
    assert modes[2000, :4].sum() < 1e-2 * modes[0, :4].sum()
    assert late_rate(modes[:, 4], t, 30.0) == pytest.approx(report.spectral_abscissa, rel=0.01)


def test_default_n16_on_a_lightly_damped_beam_destabilises_nothing():
    """A damping ratio of 0.002 (aluminium strip): no growth predicted, far above the minimum."""
    k = default_design(16)
    report = closed_loop_check(ST.system(16), PLANT, ST.gains, k, DT, damping_ratio=0.002)
    assert report.stable and report.growing == [] and report.modes_with('destabilised') == []
    assert report.modes_with('damped')[:4] == [1, 2, 3, 4]
    assert 'stable, slowest decay rate 0.8845 1/s' in report.one_line()
    zeta_min = minimum_damping(ST.system(16), PLANT, ST.gains, k, DT, steps=6)
    assert 0 < zeta_min < 1e-4
    plant = ModalPlant(PLANT, DT, paper_start(PLANT.omega), damping_ratio=0.002)
    t, energy, _, _, _ = simulate_closed_loop(plant, Observer(ST.system(16), ST.gains, DT), k,
                                              20000)
    assert energy[-1] < 1e-3 * energy[0]
    # the slowest decay left: what the check predicts
    assert late_rate(energy, t, 10.0) == pytest.approx(report.spectral_abscissa, rel=0.1)


def test_offline_goals_n16():
    """Modes 1-4 fall > 100x in 2 s, RMS body displacement under the 2 Hz sine > 5x lower."""
    (row,) = control_study(ST, modes=(16,), sine_seconds=10.0)
    closed, opened = row['closed'], row['open']
    assert opened['energy_modes'][2] == pytest.approx(opened['energy_modes'][0], rel=1e-9)
    assert closed['energy_modes'][2] < 1e-2 * closed['energy_modes'][0]
    assert opened['rms'] > 5 * closed['rms']
    assert closed['clipped_free'] == 0 and closed['clipped_sine'] == 0
    assert np.all(np.array(closed['peak_command']) <= [44.5, 0.34, 0.34])


def test_finite_element_plant_agrees_with_the_check():
    """An independent beam (finite elements, physical outputs): same prediction, confirmed."""
    st = Settings({'output_model': 'physical'})
    fem = build_fem_system(st.beam, 200)
    fem = dataclasses.replace(fem, omega=fem.omega[:100], b1=fem.b1[:100], c1=fem.c1[:, :100])
    k = default_design(16, st)
    zeta = 0.002
    on_fem = closed_loop_check(st.system(16), fem, st.gains, k, DT, damping_ratio=zeta)
    on_modal = closed_loop_check(st.system(16), st.plant_system(100), st.gains, k, DT,
                                 damping_ratio=zeta)
    assert on_fem.stable and on_modal.stable
    assert on_fem.spectral_abscissa == pytest.approx(on_modal.spectral_abscissa, rel=1e-3)
    for a, b in zip(on_fem.per_mode[:4], on_modal.per_mode[:4]):
        assert a.closed_loop_rate == pytest.approx(b.closed_loop_rate, rel=1e-3)
    plant = ModalPlant(fem, DT, paper_start(fem.omega), damping_ratio=zeta)
    t, _, _, modes, _ = simulate_closed_loop(plant, Observer(st.system(16), st.gains, DT), k,
                                             40000, record=(0, 4))
    # plant modes 1 and 5 (the slowest: the controller takes damping from it) decay as checked
    late = t >= 20.0
    for col, j in enumerate((0, 4)):
        slope = np.polyfit(t[late], np.log(modes[late, col]), 1)[0] / 2
        assert slope == pytest.approx(on_fem.per_mode[j].closed_loop_rate, rel=0.01)
    assert on_fem.per_mode[4].closed_loop_rate == pytest.approx(on_fem.spectral_abscissa)
    assert 5 in on_fem.less_damped and on_fem.modes_with('destabilised') == []


def test_check_catches_a_high_gain_design_n16_on_a_damped_beam():
    """1e4 /J on modes 1-4 with the patches at Bryson weight: grows at 14.9 1/s at zeta 0.002."""
    k = design_lqr(ST.system(16), DT, [1e4] * 4, default_input_weights(rho=(1.0, 1.0)))
    report = closed_loop_check(ST.system(16), PLANT, ST.gains, k, DT, damping_ratio=0.002)
    assert not report.stable and 10 < report.spectral_abscissa < 20
    plant = ModalPlant(PLANT, DT, paper_start(PLANT.omega), damping_ratio=0.002)
    t, energy, _, _, _ = simulate_closed_loop(plant, Observer(ST.system(16), ST.gains, DT), k,
                                              3000)
    assert energy[-1] > 1e20 * energy[0]
    assert late_rate(energy, t, 2.0) == pytest.approx(report.spectral_abscissa, rel=0.02)
