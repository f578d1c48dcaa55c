"""``beam-observer spillover``: the steady floors and their sensitivity (issue 12)."""

import csv
import os

from beam_observer.cli import main
from beam_observer.config.settings import Settings
from beam_observer.studies.spillover import floor, input_signals, settling
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')


def test_floor_is_the_median_of_the_last_third():
    assert floor([100.0, 100.0, 100.0, 100.0, 2.0, 3.0]) == 2.5   # the last 2 of 6
    assert floor(np.arange(9.0)) == 7.0
    assert settling(np.ones(30)) == 1.0
    assert settling(np.exp(-np.arange(30.0))) < 1e-3


def test_chirp_sweeps_2_to_50_hz_once_in_the_last_third():
    sig = input_signals(Settings(), 'chirp', 9.0)[0]
    assert (sig.kind, sig.frequency, sig.frequency_end, sig.duration) == ('chirp', 2, 50, 3.0)


def test_spillover_table_csv_plot_and_progress(tmp_path, capsys):
    out, png = tmp_path / 'floors.csv', tmp_path / 'floors.png'
    assert main(['spillover', '--config', CONFIG, '--modes', '4', '8', '--plant-modes', '30',
                 '--gains', '6', '--t-end', '1.5', '--csv', str(out), '--plot', str(png)]) == 0
    captured = capsys.readouterr()
    assert 'spillover plant modal 30: 100%' in captured.err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    # nominal: sine and chirp; five parameter-error cases with the sine; 2 N x 1 gamma each
    assert len(rows) == (2 + 5) * 2
    assert {r['case'] for r in rows} == {'nominal', 'EI +2%', 'EI -2%', 'body mass +10%',
                                         'body mass -10%', 'sensor 1 +5 mm'}
    for r in rows:
        e2, s2 = float(r['e_norm_sq']), float(r['state_error_sq'])
        assert 0 < e2 <= s2 and float(r['deflection_error']) > 0
        assert e2 < float(r['e_norm_sq_start']) and float(r['settling']) > 0
    nominal = {(r['input'], r['modes']): float(r['e_norm_sq']) for r in rows
               if r['case'] == 'nominal'}
    ei = {r['modes']: float(r['e_norm_sq']) for r in rows if r['case'] == 'EI +2%'}
    assert nominal[('sine', '8')] < nominal[('sine', '4')]   # more modes, lower floor
    assert ei['8'] > nominal[('sine', '8')]      # a stiffness error raises the floor
    assert png.stat().st_size > 10000


def test_spillover_refuses_too_few_plant_modes(capsys):
    assert main(['spillover', '--quiet', '--modes', '6', '40', '--plant-modes', '20',
                 '--gains', '6', '--t-end', '0.1', '--no-sensitivity']) == 2
    assert capsys.readouterr().err.startswith('beam-observer: error: plant.modes ')
