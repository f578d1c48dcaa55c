"""``beam-observer control``: the check's table, the study, one-line errors, exit 2 (issue 14)."""

import os

from beam_observer.cli import main
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')


def test_control_prints_the_abscissa_and_the_verdict_table(capsys):
    assert main(['control', '--config', CONFIG, '--modes', '16', '--plant-modes', '100',
                 '--damping-ratio', '0.002']) == 0
    out = capsys.readouterr().out
    assert 'spectral abscissa -0.884' in out and ': stable' in out
    lines = [ln.split() for ln in out.splitlines() if ln.strip()[:1].isdigit()]
    assert [int(ln[0]) for ln in lines] == list(range(1, 101))
    assert {ln[-1] for ln in lines} <= {'damped', 'unchanged'}
    assert [ln[-1] for ln in lines[:4]] == ['damped'] * 4


def test_control_reports_the_lossless_growth(capsys):
    assert main(['control', '--config', CONFIG, '--modes', '16', '--brief']) == 0
    out = capsys.readouterr().out
    assert 'UNSTABLE' in out and 'destabilised: mode_18' in out
    assert 'spectral abscissa 0.1345' in out


def test_control_study_table_and_plot(tmp_path, capsys):
    png = tmp_path / 'control.png'
    assert main(['control', '--config', CONFIG, '--modes', '16', '--study', '--study-modes',
                 '16', '--damping-ratio', '0.002', '--plot', str(png)]) == 0
    out = capsys.readouterr().out
    row = [ln for ln in out.splitlines() if ln.startswith('| 16 |')]
    assert len(row) == 1 and '| 0.002 |' in row[0]
    assert png.stat().st_size > 10000


@pytest.mark.parametrize('argv, flag', [
    (['--modes', '16', '--mode-weights', '-1'], '--mode-weights[0] = -1.0'),
    (['--modes', '16', '--mode-weights', '0'], '--mode-weights'),
    (['--modes', '16', '--input-weights', '1', '0', '1'], '--input-weights[1] = 0.0'),
    (['--modes', '16', '--dt', '0'], '--dt = 0.0'),
    (['--modes', '16', '--dt', 'nan'], '--dt = nan'),
    (['--modes', '16', '--damping-ratio', '1.5'], '--damping-ratio = 1.5'),
    (['--modes', '16', '--gains', '6', '6'], '--gains'),
    (['--modes', '16', '--plant-modes', '8'], '--modes/--plant-modes'),
    (['--modes', '0'], '--modes/--plant-modes'),
])
def test_bad_arguments_exit_2_with_one_line(argv, flag, capsys):
    assert main(['control', '--config', CONFIG] + argv) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('beam-observer: error: ')
    assert flag in err
