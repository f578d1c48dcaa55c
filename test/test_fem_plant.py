"""The independent finite-element plant (plant.model: fem) against the modal plant (issue 12)."""

import ast
import os

from beam_observer.cli import main
from beam_observer.config.settings import Settings
from beam_observer.core.fem import build_fem_system
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.core.projection import build_plant
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ST = Settings({'output_model': 'physical'})
SINE = [InputSignal('sine', 0, 1.0, 2.0)]


def _outputs(system, t_end, dt=1e-3):
    plant = ModalPlant(system, dt)
    ys = []
    for _ in range(int(round(t_end / dt))):
        u = input_vector(SINE, system.n_inputs, plant.time)
        ys.append(plant.output())
        plant.step(u)
    return np.array(ys)


def _relative(y, ref):
    """Largest error over time relative to the largest value: (displacement, worst curvature)."""
    e = np.abs(y - ref).max(axis=0) / np.abs(ref).max(axis=0)
    return e[0], e[1:].max()


def test_fem_shares_no_code_with_the_spectral_solver():
    tree = ast.parse(open(os.path.join(ROOT, 'beam_observer', 'core', 'fem.py')).read())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported <= {'dataclasses', 'beam_observer.core.errors', 'beam_observer.core.sizes',
                        'numpy', 'scipy.linalg'}


def test_fem_and_modal_plants_agree():
    """Same beam, same 2 Hz sine, 3 s: 200 elements vs 100 modes."""
    fem = _outputs(build_fem_system(ST.beam, 200), 3.0)
    modal = _outputs(ST.plant_system(100), 3.0)
    disp, curv = _relative(fem, modal)
    print(f'fem 200 elements vs modal 100 modes: displacement {disp:.2e}, curvature {curv:.2e}')
    assert disp < 1e-4 and curv < 1e-3
    assert disp < 1e-7 and curv < 2e-4       # measured 4e-9 and 7e-5


def test_each_plant_converges_with_mesh_and_mode_count():
    """Measured orders against a 400-mode modal plant, 1 s of the sine."""
    ref = _outputs(ST.plant_system(400), 1.0)
    sizes = np.array([25, 50, 100])
    fem = np.array([_relative(_outputs(build_fem_system(ST.beam, n), 1.0), ref) for n in sizes])
    modal = np.array([_relative(_outputs(ST.plant_system(n), 1.0), ref) for n in sizes])
    order = {name: -np.polyfit(np.log(sizes), np.log(err), 1)[0]
             for name, err in (('fem displacement', fem[:, 0]), ('fem curvature', fem[:, 1]),
                               ('modal displacement', modal[:, 0]),
                               ('modal curvature', modal[:, 1]))}
    print(order)   # measured: 3.5, 1.6, 4.9, 2.9
    assert np.all(np.diff(fem, axis=0) < 0) and np.all(np.diff(modal, axis=0) < 0)
    assert order['fem displacement'] > 2.5 and order['fem curvature'] > 1.2
    assert order['modal displacement'] > 4.0 and order['modal curvature'] > 2.0


def test_projected_fem_state_reproduces_the_field_between_grid_points():
    st = Settings({'output_model': 'physical', 'plant.model': 'fem', 'plant.modes': 60,
                   'plant.fem.elements': 100})
    setup = build_plant(st, 1e-3)
    plant = setup.plant
    assert not setup.projection.matched
    for _ in range(300):
        plant.step(input_vector(SINE, 3, plant.time))
    z, m = plant.state, plant.system.n_modes
    x = np.linspace(0.013, 1.87, 97)           # not the 64-point grid
    values = plant.system.mode_values(x)
    w_fem, v_fem = (z[:m] / plant.system.omega) @ values, z[m:] @ values
    zo, obs = setup.true_state(), setup.observer_system
    shapes = obs.spectrum.shapes(x)
    w_obs, v_obs = (zo[:60] / obs.omega) @ shapes, zo[60:] @ shapes
    assert np.abs(w_obs - w_fem).max() < 1e-6 * np.abs(w_fem).max()      # measured 1.1e-7
    assert np.abs(v_obs - v_fem).max() < 1e-4 * np.abs(v_fem).max()      # measured 7.7e-6
    # the finite-element modes are the analytic ones: P_jk ~ delta_jk for the low modes
    assert np.abs(setup.projection.matrix[:20, :20] - np.eye(20)).max() < 1e-3


def test_simulate_with_the_fem_plant(tmp_path, capsys):
    path = tmp_path / 'fem.csv'
    assert main(['simulate', '--config', os.path.join(ROOT, 'config', 'beam.yaml'), '--quiet',
                 '--modes', '16', '--gains', '6', '--t-end', '0.3', '--method', 'sampled',
                 '--plant-modes', '40', '--plant-model', 'fem', '--output-model', 'physical',
                 '--csv', str(path)]) == 0
    d = np.loadtxt(path, delimiter=',', skiprows=1)
    assert d.shape == (301, 5) and np.all(d[:, 3] >= d[:, 2]) and d[-1, 2] < d[0, 2]


@pytest.mark.parametrize('model', ['paper'])
def test_fem_with_paper_outputs_is_refused(model, capsys):
    code = main(['simulate', '--quiet', '--modes', '6', '--gains', '6', '--t-end', '0.1',
                 '--method', 'sampled', '--plant-modes', '10', '--plant-model', 'fem',
                 '--output-model', model])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith('beam-observer: error: plant.model ') and '\n' not in err
