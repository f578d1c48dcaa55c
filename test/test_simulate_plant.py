"""``beam-observer simulate --plant-modes``: plant and observer side by side (issue 12)."""

import csv
import os

from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.observer import Observer
from beam_observer.core.plant import ModalPlant
from beam_observer.core.projection import ErrorMeasures, paper_start, Projection
import numpy as np
import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
COLUMNS = ['gamma', 't', 'e_norm_sq', 'state_error_sq', 'deflection_error']


def _read(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def _run(tmp_path, name, *argv):
    path = str(tmp_path / name)
    assert main(['simulate', '--config', CONFIG, '--quiet', '--csv', path, *argv]) == 0
    return _read(path)


def test_matched_plant_reproduces_the_paper_zoh_run(tmp_path):
    common = ['--modes', '6', '--gains', '6', '--t-end', '0.4', '--method', 'zoh']
    head0, paper = _run(tmp_path, 'paper.csv', *common)
    head1, plant = _run(tmp_path, 'plant.csv', *common, '--plant-modes', '6')
    assert head0 == COLUMNS[:3] and head1 == COLUMNS
    np.testing.assert_allclose(plant[:, 2], paper[:, 2], rtol=1e-10, atol=0)
    assert np.array_equal(plant[:, 3], plant[:, 2])        # no tail: state error = ||e_N||^2


def test_spillover_floor_of_the_issue(tmp_path):
    """120-mode plant, N = 16, gamma = 6, h = 1 ms, 2 Hz sine: floor about 1.9e-8 after 5 s."""
    _, d = _run(tmp_path, 'floor.csv', '--modes', '16', '--gains', '6', '--t-end', '6',
                '--method', 'sampled', '--plant-modes', '120')
    late = d[:, 1] >= 5.0
    floor = np.median(d[late, 2])
    assert 1e-8 < floor < 4e-8, floor
    assert floor < 1e-5 * d[0, 2]
    assert np.all(d[:, 3] >= d[:, 2])
    assert np.median(d[late, 3]) > floor                  # the tail beyond N counts
    assert 1e-8 < np.median(d[late, 4]) < 1e-5            # m


def test_stiffer_plant_raises_the_floor(tmp_path):
    _, d = _run(tmp_path, 'ei.csv', '--modes', '16', '--gains', '6', '--t-end', '3',
                '--method', 'sampled', '--plant-modes', '40',
                '--plant-set', f'beam.bending_stiffness={36.46 * 1.04!r}')
    floor = np.median(d[d[:, 1] >= 2.0, 2])
    assert 5e-5 < floor < 5e-4, floor                     # issue: about 1.5e-4


@pytest.mark.parametrize('argv, name', [
    (['--plant-modes', '4'], 'plant.modes'),
    (['--plant-modes', '20', '--plant-model', 'fem'], 'plant.model'),
    (['--plant-modes', '20', '--plant-set', 'beam.sensor_positions=[0.1, 0.7, 1.1, 2.5]'],
     'plant.beam.sensor_positions'),
    (['--plant-modes', '20', '--plant-set', 'bending_stiffness=3'], '--plant-set'),
    (['--plant-modes', '20', '--method', 'exact'], '--method'),
    (['--plant-set', 'beam.body_mass=0.6'], '--plant-model/--plant-set/--output-model/--seed'),
    (['--seed', '3'], '--plant-model/--plant-set/--output-model/--seed'),
    (['--plant', '--seed', '-3'], '--seed'),
])
def test_impossible_plant_is_one_line_and_status_2(argv, name, capsys):
    code = main(['simulate', '--config', CONFIG, '--quiet', '--modes', '6', '--gains', '6',
                 '--t-end', '0.01', '--method', 'sampled', *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2 and '\n' not in err and err.startswith(f'beam-observer: error: {name} ')


def test_matched_plant_still_falls_to_round_off(tmp_path):
    _, d = _run(tmp_path, 'matched.csv', '--modes', '6', '--gains', '6', '--t-end', '6',
                '--method', 'sampled', '--plant-modes', '6')
    assert d[-1, 2] < 1e-25 * d[0, 2] and d[-1, 3] == d[-1, 2] and d[-1, 4] < 1e-12


def _config(tmp_path, name, plant=None, beam=None):
    """config/beam.yaml with the ``plant`` and ``beam`` entries of the file replaced."""
    with open(CONFIG) as fh:
        doc = yaml.safe_load(fh)
    params = doc['/**']['ros__parameters']
    params['plant'].update(plant or {})
    params['beam'].update(beam or {})
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_simulate_honours_every_plant_key_of_the_file(tmp_path):
    """--plant: plant.modes, plant.beam.*, damping, initial condition, input, noise, rate."""
    plant = {'modes': 20, 'damping_ratio': 0.01, 'initial_condition': 'paper', 'rate': 500.0,
             'beam': {'bending_stiffness': 37.5},
             'input': {'kind': 'chirp', 'amplitude': 3.0, 'frequency': 1.0,
                       'frequency_end': 40.0, 'duration': 0.2},
             'noise': {'sigma': [1e-3], 'seed': 11}}
    cfg = _config(tmp_path, 'plant.yaml', plant)
    csv_path = str(tmp_path / 'run.csv')
    assert main(['simulate', '--config', cfg, '--quiet', '--csv', csv_path, '--modes', '6',
                 '--gains', '6', '--t-end', '0.3', '--method', 'sampled', '--plant']) == 0
    _, got = _read(csv_path)
    # the reference, wired by hand from the definitions of the file's keys
    st = Settings({**load_parameter_file(cfg), 'modes': 6})
    dt, n = 1 / 500.0, 150
    plant_system = st.plant_system()
    assert plant_system.n_modes == 20 and plant_system.spectrum.params.bending_stiffness == 37.5
    p = ModalPlant(plant_system, dt, paper_start(plant_system.omega, 20), damping_ratio=0.01)
    rng = np.random.default_rng(11)
    obs = Observer(st.system(), [6.0] * 5, dt, 'sampled')
    proj = Projection(st.system(20).spectrum, plant_system)
    em = ErrorMeasures(st.system(20).spectrum)
    want = []
    for k in range(n + 1):
        want.append(em(proj(p.state), obs.state).e_norm_sq)
        u = np.zeros(3)
        t = k * dt
        u[0] = 3.0 * np.sin(2 * np.pi * (1.0 * (t % 0.2) + 0.5 * (39.0 / 0.2) * (t % 0.2) ** 2))
        y = plant_system.c1 @ p.xi + 1e-3 * rng.standard_normal(5)
        obs.step(y, u)
        p.step(u)
    assert np.allclose(got[:, 1], np.arange(n + 1) * dt, rtol=1e-9)
    np.testing.assert_allclose(got[:, 2], want, rtol=1e-9, atol=0)
    # the noise of the file counts: without it (or with another seed) the run differs
    quiet = _config(tmp_path, 'quiet.yaml', {**plant, 'noise': {'sigma': [0.0], 'seed': 11}})
    for extra, path in (([], quiet), (['--seed', '12'], cfg)):
        out = str(tmp_path / 'other.csv')
        assert main(['simulate', '--config', path, '--quiet', '--csv', out, '--modes', '6',
                     '--gains', '6', '--t-end', '0.3', '--method', 'sampled', '--plant',
                     *extra]) == 0
        _, other = _read(out)
        os.remove(out)
        assert np.max(np.abs(other[:, 2] - got[:, 2])) > 1e-4 * np.max(got[:, 2])   # 5e-4


@pytest.mark.parametrize('model_zeta', [0.002, 0.0])
def test_a_damped_plant_in_the_file_and_the_model_that_knows_it(tmp_path, model_zeta):
    """plant.damping_ratio 0.002 on the matched plant: beam.damping_ratio 0.002 has no floor."""
    cfg = _config(tmp_path, 'damped.yaml', {'modes': 6, 'damping_ratio': 0.002},
                  {'damping_ratio': model_zeta})
    path = str(tmp_path / 'd.csv')
    assert main(['simulate', '--config', cfg, '--quiet', '--csv', path, '--modes', '6',
                 '--gains', '6', '--t-end', '6', '--method', 'sampled', '--plant']) == 0
    _, d = _read(path)
    late = np.median(d[d[:, 1] >= 4.0, 2]) / d[0, 2]
    if model_zeta:
        assert late < 1e-24, late        # round-off, as the lossless matched case
    else:
        assert late > 1e-12, late        # the model's missing damping leaves a floor
