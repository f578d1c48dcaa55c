"""Command line and parameter file: outputs, and one-line errors with status 2."""

import csv
import json
import os
import subprocess
import sys

from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, SCHEMA, Settings
import numpy as np
import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')


def test_config_file_matches_the_schema_defaults():
    """config/beam.yaml holds the default beam of DESIGN.md; every key is known."""
    values = load_parameter_file(CONFIG)
    defaults = {p.name: p.default for p in SCHEMA}
    # Deliberate differences, each with its reason (and a check that it is still there):
    # the Kalman filter's measurement noise of the shipped five outputs includes the
    # spillover of the unmodelled modes on curvature_1..4 (docs/noise.md); the built-in
    # default, one value for any set of outputs, cannot know the outputs.  The shipped
    # plant waits for one subscriber per per-sample topic (the launch file's observer and
    # monitor, issue 23.1); a plant node run alone starts at once by default.
    shipped = {'observer.kalman.measurement_sigma': [0.001, 0.3, 0.3, 0.3, 0.3],
               'plant.wait_for_subscribers': 1}
    for name, value in shipped.items():
        assert values.pop(name) == value and defaults[name] != value, name
    for name, value in values.items():
        assert name in defaults, name
        assert np.allclose(value, defaults[name]) if not isinstance(value, str) \
            else value == defaults[name], name
    Settings(values)


def test_modes_json(capsys):
    assert main(['modes', '--config', CONFIG, '--modes', '6', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out['omega']) == 6
    assert np.shape(out['B1']) == (6, 3) and np.shape(out['C1']) == (5, 6)
    assert out['omega'][0] == pytest.approx(18.882672332, rel=1e-9)
    assert {c['name'] for c in out['checks']} >= {'assumption_1', 'assumption_4', 'gains'}


def test_simulate_writes_long_csv_and_plot(tmp_path, capsys):
    path, png = tmp_path / 'e.csv', tmp_path / 'e.png'
    rc = main(['simulate', '--config', CONFIG, '--modes', '6', '--gains', '0.8', '6',
               '--t-end', '0.5', '--method', 'sampled', '--csv', str(path), '--plot', str(png),
               '--quiet'])
    assert rc == 0
    rows = list(csv.reader(open(path)))
    assert rows[0] == ['gamma', 't', 'e_norm_sq']
    assert len(rows) == 1 + 2 * 501
    first = [r for r in rows[1:] if r[0] == '6']
    e = np.array([float(r[2]) for r in first])
    assert e[0] == pytest.approx(2 * np.sum(1 / (np.arange(1, 7) * np.array(
        json_omega(6))) ** 2), rel=1e-12)
    assert np.all(np.diff(e) <= 0)
    assert png.stat().st_size > 10000


def json_omega(n):
    s = Settings(load_parameter_file(CONFIG))
    return s.system(n).omega


def test_decay_json(capsys):
    assert main(['decay', '--config', CONFIG, '--modes', '6', '16', '--gains', '6', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r['modes'], r['gamma']) for r in rows] == [(6, 6.0), (16, 6.0)]
    assert all(r['rate'] > 0 and r['slowest_mode'] >= 1 for r in rows)


def _bad_config(tmp_path, edit):
    doc = yaml.safe_load(open(CONFIG))
    edit(doc['/**']['ros__parameters'])
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


@pytest.mark.parametrize('edit, expect', [
    (lambda p: p.update(typo_key=1), 'typo_key'),
    (lambda p: p['observer'].update(gains=[6.0, -1.0, 6.0, 6.0, 6.0]), 'observer.gains'),
    (lambda p: p['beam'].update(sensor_positions=[0.075, 0.716, 1.128, 2.5]),
     'beam.sensor_positions'),
    (lambda p: p['beam'].update(body_position=3.0), 'beam.body_position'),
    (lambda p: p.update(modes=0), 'modes'),
    (lambda p: p['observer'].update(gains=[6.0, 6.0]), 'observer.gains'),
])
def test_bad_config_is_one_line_and_status_2(tmp_path, edit, expect):
    """Run as a subprocess: exit status 2, a single stderr line naming the parameter."""
    path = _bad_config(tmp_path, edit)
    proc = subprocess.run([sys.executable, '-m', 'beam_observer', 'modes', '--config', path],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert expect in lines[0] and 'Traceback' not in proc.stderr


def test_missing_config_file_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'beam_observer', 'modes', '--config',
                           str(tmp_path / 'nope.yaml')], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_node_specific_block_overrides_wildcard(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'modes': 8}},
                                    '/beam/observer_node': {'ros__parameters': {'modes': 12}}}))
    assert load_parameter_file(str(path))['modes'] == 12


def test_model_refusals_name_the_argument_and_the_cli_the_flag(capsys):
    """Issue 11.4: the model raises in its own argument names; the CLI says the flag."""
    from beam_observer.studies.atlas import decay_atlas, log_grid, slowest_eigenvalue
    from beam_observer.core.beam import BeamParameters
    from beam_observer.studies.design import tune_gains
    from beam_observer.core.errors import ParameterError
    from beam_observer.core.observer import Observer
    from beam_observer.core.plant import InputSignal, ModalPlant
    system = Settings({'modes': 4}).system()
    for call, name in [(lambda: log_grid('1:x:3'), 'spec'),
                       (lambda: slowest_eigenvalue(system, [6.0] * 5, 'sampled', 0.0), 'dt'),
                       (lambda: slowest_eigenvalue(system, [6.0] * 5, 'rk4', 1e-3), 'method'),
                       (lambda: decay_atlas(BeamParameters(), [0], [6.0], 1e-3), 'modes'),
                       (lambda: tune_gains(system, 'sampled', 0.0), 'dt'),
                       (lambda: Observer(system, [6.0] * 5, 0.0), 'dt'),
                       (lambda: Observer(system, [6.0] * 4, 1e-3), 'gains'),
                       (lambda: ModalPlant(system, -1.0), 'dt'),
                       (lambda: InputSignal('nope'), 'kind')]:
        with pytest.raises(ParameterError) as err:
            call()
        assert err.value.name == name, err.value
        assert not any(s in str(err.value) for s in ('--', 'observer.', 'plant.')), err.value
    for argv, flag in [(['decay', '--atlas', '--gains-grid', '1:x:3', '--modes-max', '2'],
                        "--gains-grid = '1:x:3'"),
                       (['decay', '--modes', '-1', '--gains', '6'], '--modes = -1')]:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f'beam-observer: error: {flag}: expected') and '\n' not in err, err
