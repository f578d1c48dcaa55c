"""The simulated plant: plant.modes, plant.beam.* overrides and their refusals (issue 12)."""

from beam_observer.config.settings import Settings
from beam_observer.core.errors import ParameterError
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.studies.analysis import paper_initial_error
import numpy as np
import pytest


def test_matched_plant_is_todays_modal_plant_bit_for_bit():
    st = Settings({'plant.modes': 16})
    today, plant_system = st.system(), st.plant_system()
    for name in ('omega', 'b1', 'c1'):
        assert np.array_equal(getattr(today, name), getattr(plant_system, name)), name
    sine = [InputSignal('sine', 0, 1.0, 2.0)]
    a = ModalPlant(today, 1e-3, paper_initial_error(today))
    b = ModalPlant(plant_system, 1e-3, paper_initial_error(plant_system))
    for _ in range(300):
        assert np.array_equal(a.output(), b.output())
        u = input_vector(sine, today.n_inputs, a.time)
        a.step(u)
        b.step(u)
    assert np.array_equal(a.state, b.state)


def test_default_plant_is_richer_and_shares_the_first_modes():
    st = Settings()
    plant_system = st.plant_system()
    assert plant_system.n_modes == 100 and st.system().n_modes == 16
    np.testing.assert_allclose(plant_system.omega[:16], st.system().omega, rtol=1e-13)


def test_plant_beam_overrides_only_the_plant():
    st = Settings({'plant.beam.bending_stiffness': 36.46 * 1.04,
                   'plant.beam.sensor_positions': [0.08, 0.716, 1.128, 1.555]})
    assert st.beam.bending_stiffness == 36.46 and st.beam.sensor_positions[0] == 0.075
    beam = st.plant_beam()
    assert beam.bending_stiffness == pytest.approx(36.46 * 1.04)
    assert beam.sensor_positions[0] == 0.08 and beam.body_mass == st.beam.body_mass
    # the bare-beam part of the spectrum scales with sqrt(EI): high modes by sqrt(1.04)
    ratio = st.plant_system(60).omega[-1] / st.system(60).omega[-1]
    assert ratio == pytest.approx(np.sqrt(1.04), rel=1e-3)


@pytest.mark.parametrize('values, name', [
    ({'plant.modes': 8}, 'plant.modes'),
    ({'plant.model': 'fem'}, 'plant.model'),
    ({'plant.beam.sensor_positions': [0.075, 0.716, 1.128, 2.0]}, 'plant.beam.sensor_positions'),
    ({'plant.beam.sensor_positions': [0.075]}, 'plant.beam.sensor_positions'),
    ({'plant.beam.body_mass': -1.0}, 'plant.beam.body_mass'),
    ({'plant.beam.length': 2.0}, 'plant.beam.length'),
    ({'plant.fem.elements': 3, 'plant.model': 'fem', 'output_model': 'physical'},
     'plant.fem.elements'),
])
def test_impossible_plants_are_refused_by_name(values, name):
    # a value outside its schema range is refused when the settings are built,
    # a combination when the plant is
    with pytest.raises(ParameterError) as err:
        Settings(values).plant_system()
    assert err.value.name == name
    assert '\n' not in str(err.value)
