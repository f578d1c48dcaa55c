"""``beam-observer simulate --plant-modes``: plant and observer side by side (issue 12)."""

import csv
import os

from beam_observer.cli import main
import numpy as np
import pytest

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
    (['--plant-set', 'beam.body_mass=0.6'], '--plant-model/--plant-set/--output-model'),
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
