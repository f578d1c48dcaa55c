"""
Hostile CLI options and parameter files (issue 19.7): exit 2, one line, before any work.

Every case goes through the CLI's ``main`` (and one through a subprocess):
the exit status is 2, stderr is one line that names the option or the file,
and stdout is empty, so that no part of the work ran (``simulate`` prints a
line per gain as it finishes one).
"""

import os
import subprocess
import sys

from beam_observer import cli
from beam_observer.config import options
import pytest

SIM = ['simulate', '--modes', '2', '--gains', '1', '--quiet']


def _refused(capsys, argv, *words):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert out == '', out
    assert len(lines) == 1 and lines[0].startswith('beam-observer: error: '), err
    assert 'Traceback' not in err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize('extra, option', [
    (['--t-end', 'nan'], '--t-end'),
    (['--t-end', 'inf'], '--t-end'),
    (['--t-end', '1', '--dt', 'nan'], '--dt'),
    (['--t-end', '1', '--gains', 'inf'], '--gains'),
    (['--t-end', '1', '--dt', '1e300'], '--dt'),
    (['--t-end', '0'], '--t-end'),
    (['--t-end', '1', '--dt=-1e-3'], '--dt'),
])
def test_simulate_refuses_non_finite_and_empty_runs(capsys, extra, option):
    _refused(capsys, SIM + extra, option)


@pytest.mark.parametrize('extra', [
    ['--t-end', '1e12'],
    ['--t-end', '5', '--dt', '1e-12'],
    ['--t-end', '1e5', '--dt', '1e-3'],
])
def test_simulate_refuses_a_run_that_does_not_fit_in_memory(capsys, extra):
    line = _refused(capsys, SIM + extra, '--t-end/--dt', 'GiB', 'samples')
    assert 'at most 2 GiB' in line


def test_the_memory_estimate_is_the_samples_kept():
    """(t_end / dt + 1) samples x (2 N + 2) values x 8 bytes per gain, against the budget."""
    # 1e5 s at 1 ms, N = 2, one gain: 1e8 samples x 6 values x 8 B = 4.8e9 B
    with pytest.raises(options.ParameterError, match='4.47 GiB'):
        options.check_run_length(1e5, 1e-3, 4, budget=2 << 30)
    # just under the budget: accepted, and the number of steps is returned
    steps = options.check_run_length(10.0, 1e-3, 4, budget=10001 * 6 * 8 + 1)
    assert steps == 10000
    with pytest.raises(options.ParameterError):
        options.check_run_length(10.0, 1e-3, 4, budget=10001 * 6 * 8 - 1)
    assert 0 < options.memory_budget() <= options.MAX_RUN_BYTES


@pytest.mark.parametrize('make, option', [
    (lambda d: str(d), '--plot'),                              # an existing directory
    (lambda d: str(d / 'missing' / 'x.png'), '--plot'),        # a missing parent
    (lambda d: '/proc/beam_observer_test.png', '--plot'),      # where no file can be made
    (lambda d: str(d / 'x.txt'), '--plot'),                    # an unknown extension
    (lambda d: str(d / 'noext'), '--plot'),
    (lambda d: '', '--plot'),
])
def test_simulate_refuses_a_plot_it_cannot_write_before_the_run(capsys, tmp_path, make, option):
    _refused(capsys, SIM + ['--t-end', '1', '--plot', make(tmp_path)], option)
    assert sorted(os.listdir(tmp_path)) == []                  # nothing left behind


def test_simulate_refuses_a_csv_that_is_a_directory(capsys, tmp_path):
    _refused(capsys, SIM + ['--t-end', '1', '--csv', str(tmp_path)], '--csv', 'directory')


def test_good_outputs_are_written(capsys, tmp_path):
    png, csv = tmp_path / 'e.png', tmp_path / 'e.csv'
    assert cli.main(SIM + ['--t-end', '0.01', '--plot', str(png), '--csv', str(csv)]) == 0
    out, _ = capsys.readouterr()
    assert png.stat().st_size > 0 and csv.read_text().startswith('gamma,t,e_norm_sq')
    assert 'gamma = 1:' in out


def _config(tmp_path, data):
    path = tmp_path / 'hostile.yaml'
    path.write_bytes(data)
    return str(path)


@pytest.mark.parametrize('data, words', [
    (b'/**:\n  ros__parameters:\n    modes: ' + b'[' * 3000 + b']' * 3000 + b'\n',
     ('nesting of at most 32',)),
    (b'/**:\n  ros__parameters:\n'
     + b''.join(b'  ' * (i + 2) + b'k%d:\n' % i for i in range(100)) + b'  ' * 102 + b'1\n',
     ('nesting',)),
    (b'/**:\n  ros__parameters:\n    modes: 6\n    # caf\xe9\n', ('UTF-8',)),
    (b'/**:\n  ros__parameters:\n    modes: ' + b'7' * 5000 + b'\n', ('at most 64 digits',)),
])
def test_hostile_parameter_files_are_refused_naming_the_file(capsys, tmp_path, data, words):
    path = _config(tmp_path, data)
    line = _refused(capsys, ['modes', '--config', path], '--config', 'hostile.yaml', *words)
    assert len(line) < 400


def test_a_parameter_file_above_the_size_cap_is_refused_unread(capsys, tmp_path):
    path = tmp_path / 'big.yaml'
    with open(path, 'wb') as fh:         # 100 MB (sparse): the cap refuses it by its size
        fh.write(b'/**:\n  ros__parameters:\n    modes: 6\n')
        fh.truncate(100 * 10**6)
    _refused(capsys, ['modes', '--config', str(path)], '--config', 'big.yaml', '1 MiB')


def test_a_parameter_file_that_is_a_directory_or_missing(capsys, tmp_path):
    _refused(capsys, ['modes', '--config', str(tmp_path)], '--config', 'a regular file')
    _refused(capsys, ['modes', '--config', str(tmp_path / 'none.yaml')], '--config')
    _refused(capsys, ['modes', '--config', '/dev/zero'], '--config', 'a regular file')
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)                      # (opening it would wait for a writer for ever)
    _refused(capsys, ['modes', '--config', str(fifo)], '--config', 'a regular file')


def test_the_shipped_config_passes_the_checks():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    text = options.read_parameter_text(os.path.join(root, 'config', 'beam.yaml'))
    assert 'ros__parameters' in text


def test_as_a_subprocess_one_line_and_exit_2():
    p = subprocess.run([sys.executable, '-m', 'beam_observer', *SIM, '--t-end', 'nan'],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stdout == '' and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert '--t-end' in p.stderr and 'Traceback' not in p.stderr


def test_a_missing_directory_with_control_characters_is_echoed_escaped(capsys, tmp_path):
    """The missing parent was printed raw: a newline and a terminal escape got through."""
    path = str(tmp_path / 'no\n\x1b[31mFAKE' / 'x.csv')
    _refused(capsys, SIM + ['--t-end', '1', '--csv', path], '--csv', 'existing directory')
