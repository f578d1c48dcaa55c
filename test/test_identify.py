"""
``beam-observer identify``: the beam's parameters from recorded inputs and outputs (issue 21.2).

The forward model is checked against the plant it reuses (`ModalPlant` with
`DampedFlow`, stepped sample by sample), the closed-form Gram matrix against
the explicit one, the fit against a modal truth it can match exactly, and, in
the slow tests, against the independent finite-element plant (docs/identify.md).
"""

import json
import os

from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.modal import build_system
from beam_observer.core.plant import ModalPlant
from beam_observer.recorded.signals import held_inputs, read_signals, write_signals
from beam_observer.studies import identify as ident
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
STRUCTURAL = ('beam.bending_stiffness', 'beam.linear_density', 'beam.body_mass',
              'beam.spring_stiffness')


@pytest.fixture(scope='module')
def values():
    v = load_parameter_file(CONFIG)
    v['output_model'] = 'physical'
    return v


def _truth(values, n_modes=20):
    return build_system(ident.true_beam(values), n_modes, 'physical')


@pytest.fixture(scope='module')
def matched(values):
    """5 s at 500 Hz of a 1-60 Hz chirp (modes 1-4): a 20-mode truth, the issue's offsets."""
    return ident.record_plant(_truth(values), 2e-3, 5.0, ident.chirp(1.0, 1.0, 60.0, 5.0),
                              damping_ratio=ident.TRUTH_DAMPING)


# -- the forward model ------------------------------------------------------------------
@pytest.mark.parametrize('zeta', [0.0, 0.01])
def test_forward_model_is_the_plants_flow(values, zeta):
    """The per-mode filters and the free response give what ModalPlant's loop gives."""
    system = build_system(ident.base_beam(values), 12, 'physical')
    rng = np.random.default_rng(1)
    z0 = rng.standard_normal(2 * system.n_modes) * 1e-3
    u = rng.standard_normal((400, system.n_inputs))
    plant = ModalPlant(system, 1e-3, z0, damping_ratio=zeta)
    y = np.empty((400, system.n_outputs))
    for k in range(400):
        y[k] = plant.output()
        plant.step(u[k])
    model = ident.simulate_outputs(system, zeta, 1e-3, u, z0)
    assert np.max(np.abs(model - y)) < 1e-9 * np.max(np.abs(y))


def test_closed_form_gram_is_the_explicit_one(values):
    """The geometric-sum Gram matrix of the free response equals the sum over samples."""
    system = build_system(ident.base_beam(values), 8, 'physical')
    n, zeta, step = 700, 0.003, 2e-3
    w = np.ones(system.n_outputs)
    proj = ident._Projector(system.c1, w, ident.free_poles(system.omega, zeta, step), n)
    cos, sin = ident.free_basis(system.omega, zeta, step, n)
    rng = np.random.default_rng(2)
    coef = rng.standard_normal(2 * system.n_modes)
    xi = cos * coef[:8] + sin * coef[8:]
    res, fitted = proj(xi @ system.c1.T)              # a pure free response: removed
    assert np.max(np.abs(res)) < 1e-9 * np.max(np.abs(xi @ system.c1.T))
    assert np.allclose(fitted, coef, rtol=1e-6, atol=1e-9)


# -- the fit ----------------------------------------------------------------------------
def test_matched_modal_truth_is_found(values, matched):
    """From config/beam.yaml's values to the truth (EI +3 %, rho -2 %, m -8 %, kappa +6 %)."""
    rec = ident.check_record(matched, values)
    res = ident.identify(rec, values, modes=20)
    truth = ident.true_values(values)
    assert res.identified.all()
    for name, value, err in zip(res.names, res.value, res.stderr):
        assert abs(value / truth[name] - 1) < 1e-6, (name, value, truth[name])
        assert np.isfinite(err) and err > 0
    assert res.residual_rms < 1e-6 < res.residual_rms_start
    # the four structural parameters move together (frequencies fix their ratios)
    assert any(abs(r) > 0.9 for _, _, r in res.correlations())


def test_unexcited_parameter_is_named_and_left_at_start(values, matched):
    """A patch position with no piezo input: named, left at its start, no standard error."""
    rec = ident.check_record(matched, values, free=('beam.bending_stiffness',
                                                    'beam.patch_starts[0]'))
    res = ident.identify(rec, values, free=('beam.bending_stiffness', 'beam.patch_starts[0]'),
                         modes=20)
    start = ident.start_values(values, ['beam.patch_starts[0]'])[0]
    assert res.identified.tolist() == [True, False]
    assert res.value[1] == start and np.isnan(res.stderr[1])
    assert any('patch_starts[0]' in line and 'not determined' in line
               for line in res.unidentified)
    assert 'beam.patch_starts[0]' not in res.values()
    text = ident.parameter_file_text(res, rec)
    assert 'patch_starts' not in text.split('/**:')[1]


# -- bad data ---------------------------------------------------------------------------
def _bad(values, record, **kw):
    with pytest.raises(ident.IdentifyError) as info:
        ident.check_record(record, values, **kw)
    text = str(info.value)
    assert '\n' not in text and len(text) < 400
    return text


def test_bad_data_gets_one_line(values, matched):
    rec = matched
    short = ident.Record(rec.t[:250], rec.u[:250], rec.y[:250], rec.input_names,
                         rec.output_names)
    assert 'too short' in _bad(values, short)
    zero = ident.Record(rec.t, 0 * rec.u, rec.y, rec.input_names, rec.output_names)
    assert 'every input is zero' in _bad(values, zero)
    y = rec.y.copy()
    y[1234, 2] = np.nan          # t = 2.468 s
    nan = ident.Record(rec.t, rec.u, y, rec.input_names, rec.output_names)
    assert 'curvature_2 is nan at sample 1234' in _bad(values, nan)
    fewer = ident.Record(rec.t, rec.u, rec.y[:, :3], rec.input_names, rec.output_names[:3])
    assert 'the data has 3 outputs, the config 5' in _bad(values, fewer)
    gap = ident.Record(np.delete(rec.t, 100), np.delete(rec.u, 100, 0),
                       np.delete(rec.y, 100, 0), rec.input_names, rec.output_names)
    assert 'a gap of' in _bad(values, gap)
    assert 'observer.rate' in _bad(values, rec, rate=1000.0)
    low = ident.record_plant(_truth(values), 2e-3, 5.0, ident.chirp(1.0, 1.0, 8.0, 5.0))
    assert 'modes 2 and up are not excited' in _bad(values, low)


def _csv(tmp_path, record):
    path = str(tmp_path / 'data.csv')
    ident.write_csv(path, record)
    return path


def test_cli_bad_data_exit_2_nothing_written(tmp_path, values, matched, capsys):
    rec = matched
    zero = ident.Record(rec.t, 0 * rec.u, rec.y, rec.input_names, rec.output_names)
    out = tmp_path / 'cal.yaml'
    overlay = tmp_path / 'physical.yaml'
    overlay.write_text('/**:\n  ros__parameters:\n    output_model: physical\n')
    rc = main(['identify', _csv(tmp_path, zero), '--config', CONFIG, '--params-file',
               str(overlay), '-o', str(out), '--quiet'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not out.exists()
    assert len(err) == 1 and 'every input is zero' in err[0]
    assert main(['identify', str(tmp_path / 'missing.bag'), '--config', CONFIG,
                 '-o', str(out), '--quiet']) == 2
    assert not out.exists()


# -- the data paths and the parameter file ---------------------------------------------
def test_bag_round_trip(tmp_path, matched):
    bag = str(tmp_path / 'rec')
    write_signals(bag, matched.t, matched.u, matched.y, matched.input_names,
                  matched.output_names)
    sig = read_signals(bag)
    keep, u = held_inputs(sig['outputs'], sig['inputs'])
    assert keep.size == matched.t.size
    assert np.array_equal(u, matched.u) and np.array_equal(sig['outputs'].values, matched.y)
    assert sig['outputs'].names == matched.output_names
    assert np.allclose((sig['outputs'].stamps - sig['outputs'].stamps[0]) / 1e9, matched.t,
                       atol=1e-9)


def test_cli_writes_a_parameter_file_every_command_takes(tmp_path, matched, capsys):
    bag = str(tmp_path / 'rec')
    write_signals(bag, matched.t, matched.u, matched.y, matched.input_names,
                  matched.output_names)
    overlay = tmp_path / 'physical.yaml'
    overlay.write_text('/**:\n  ros__parameters:\n    output_model: physical\n')
    out = tmp_path / 'cal.yaml'
    rc = main(['identify', bag, '--config', CONFIG, '--params-file', str(overlay), '-o',
               str(out), '--free', *STRUCTURAL, '--fit-modes', '20', '--json', '--quiet'])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    got = {p['name']: p['value'] for p in report['parameters']}
    cal = load_parameter_file(str(out))
    assert sorted(cal) == sorted(STRUCTURAL)             # the identified keys only
    for key in STRUCTURAL:
        assert cal[key] == got[key]
    st = Settings({**load_parameter_file(CONFIG), **cal})
    assert st.beam.bending_stiffness == got['beam.bending_stiffness']
    text = out.read_text()
    assert '# data: ' + bag in text and 'residual RMS' in text
    # a CLI command takes it on top of the usual config
    assert main(['modes', '--config', CONFIG, '--params-file', str(out), '--json']) == 0
    omega = json.loads(capsys.readouterr().out)['omega']
    assert omega[0] == pytest.approx(float(st.system(1).omega[0]), rel=1e-12)


# -- against the independent finite-element plant (slow) -------------------------------
def _floors(values, plant, models, sigma=None):
    """
    Return the observer's floor (N = 16, physical, gamma 100, 2 Hz sine, 10 s) per model.

    `plant`: the plant's keys over `values`; `models`: label -> ``beam.*``
    values for the observer; `sigma`: the plant's sensor noise (one seed, the
    same realisation for every model), None for exact outputs.
    """
    from beam_observer.core.observer import Observer
    from beam_observer.core.plant import InputSignal
    from beam_observer.core.projection import build_plant
    from beam_observer.studies.spillover import floor, simulate_spillover
    truth = ident.true_values(values)
    base = {**values, 'modes': 16, 'plant.damping_ratio': ident.TRUTH_DAMPING, **plant,
            **{f'plant.{k}': v for k, v in truth.items() if k != 'beam.damping_ratio'}}
    if sigma is not None:
        base.update({'plant.noise.sigma': [float(x) for x in sigma], 'plant.noise.seed': 1000})
    floors = {}
    for label, model in models.items():
        st = Settings({**base, **model})
        setup = build_plant(st, 1e-3, noise=sigma is not None)
        obs = Observer(setup.observer_system.truncated(16), [100.0] * 5, 1e-3, 'sampled',
                       damping_ratio=st['beam.damping_ratio'])
        _, e2, _, _ = simulate_spillover(setup, obs, 10000,
                                         [InputSignal('sine', 0, 1.0, 2.0)], 10)
        floors[label] = floor(e2)
    return floors


@pytest.mark.slow
def test_finite_element_truth_and_the_floor(values):
    """
    30 s chirp on the FEM beam (the issue's offsets, zeta 0.002): within 0.1 % / 5 %.

    Then the observer (N = 16, physical, gamma 100, sine) on that plant: its floor with
    the calibrated values within 3x of the floor with the true ones, and far below the
    floor with the config's.  The plant has 800 elements: the mesh's own error in the
    beam's compliance (O(h^2): -1.0e-4 at 200 elements, -2.6e-5 at 400, -6.9e-6 at
    800) is what the fit finds and the floor grows with its square (41x, 6.8x, 1.46x:
    docs/identify.md, "The mesh"), so the truth must be finer than the check.
    """
    from beam_observer.core.fem import build_fem_system
    elements = 800
    system = build_fem_system(ident.true_beam(values), elements)
    rec = ident.record_plant(system, 1e-3, 30.0, ident.chirp(1.0, 1.0, 120.0, 10.0),
                             damping_ratio=ident.TRUTH_DAMPING)
    res = ident.identify(ident.check_record(rec, values), values)
    truth = ident.true_values(values)
    for name, value in zip(res.names, res.value):
        tol = 0.05 if name == 'beam.damping_ratio' else 1e-3
        assert abs(value / truth[name] - 1) < tol, (name, value, truth[name])
    floors = _floors(values, {'plant.model': 'fem', 'plant.fem.elements': elements},
                     {'config': {}, 'truth': truth, 'calibrated': res.values()})
    assert floors['calibrated'] < 3 * floors['truth'], floors
    assert floors['config'] > 1e5 * floors['calibrated']


@pytest.mark.slow
def test_stated_standard_errors_cover_the_truth_under_noise(values):
    """
    Sensor noise at 1 % of each output's RMS, exact modal truth, 10 s: 4 seeds.

    Every value within 3 stated standard errors of the truth, and the errors
    neither far smaller nor far larger than stated.  Then the floor on the
    plant with that sensor noise (a fresh realisation): each seed's calibrated
    observer within 10x of the true-parameter observer's, the config's far
    above (the 20-seed study, and the floor on a noise-free plant, which the
    noise leaves 28-63x above: ``bench/identify_noise.py``, docs/identify.md).
    """
    system = build_system(ident.true_beam(values), 100, 'physical')
    clean = ident.record_plant(system, 1e-3, 10.0, ident.chirp(1.0, 1.0, 120.0, 10.0),
                               damping_ratio=ident.TRUTH_DAMPING)
    sigma = 0.01 * np.sqrt(np.mean((clean.y - clean.y.mean(axis=0)) ** 2, axis=0))
    truth = ident.true_values(values)
    z = []
    models = {'truth': truth, 'config': {}}
    for seed in range(1, 5):
        y = clean.y + np.random.default_rng(seed).standard_normal(clean.y.shape) * sigma
        rec = ident.Record(clean.t, clean.u, y, clean.input_names, clean.output_names)
        res = ident.identify(ident.check_record(rec, values), values)
        assert res.identified.all()
        assert abs(res.residual_rms / 0.01 - 1) < 0.05        # the fit leaves the noise
        z.append([(v - truth[n]) / e for n, v, e in zip(res.names, res.value, res.stderr)])
        models[seed] = res.values()
    z = np.array(z)
    assert np.all(np.abs(z) < 3), z
    assert 0.05 < np.sqrt(np.mean(z ** 2)) < 2, z            # errors of the stated size
    floors = _floors(values, {'plant.modes': 100}, models, sigma)
    for seed in range(1, 5):
        assert floors[seed] < 10 * floors['truth'], floors
    assert floors['config'] > 1e3 * floors['truth'], floors


def test_spillover_observer_takes_the_models_damping(values):
    """spillover_study gives the observer beam.damping_ratio (the identified damping)."""
    from beam_observer.studies.spillover import spillover_study
    base = {**values, 'modes': 6, 'plant.modes': 6, 'plant.damping_ratio': 0.02}
    floors = []
    for zeta in (0.0, 0.02):
        st = Settings({**base, 'beam.damping_ratio': zeta})
        rows = spillover_study(st, [6], [100.0], 1e-3, 3.0, inputs=('sine',),
                               cases=('nominal',))
        floors.append(rows[0]['e_norm_sq'])
    # the matched damped model decays on (2e-9 after 3 s); the lossless one stops (2e-5)
    assert floors[1] < 1e-2 * floors[0]


# -- part 3: every kind of bad data through the command line ---------------------------
def _edit(rec, t=None, u=None, y=None, outputs=None):
    return ident.Record(rec.t if t is None else t, rec.u if u is None else u,
                        rec.y if y is None else y, rec.input_names,
                        rec.output_names if outputs is None else outputs)


def _short(rec):
    return _edit(rec, rec.t[:250], rec.u[:250], rec.y[:250])


def _nan(rec):
    y = rec.y.copy()
    y[1234, 2] = np.nan
    return _edit(rec, y=y)


def _gap(rec):
    return _edit(rec, np.delete(rec.t, 100), np.delete(rec.u, 100, 0),
                 np.delete(rec.y, 100, 0))


def _clipped_input(rec):
    u = rec.u.copy()
    u[:, 0] = np.clip(100 * u[:, 0], -44.5, 44.5)       # config/beam.yaml's input_limits
    return _edit(rec, u=u)


def _saturated_output(rec):
    y = rec.y.copy()
    y[:, 1] = np.minimum(y[:, 1], 0.5 * y[:, 1].max())
    return _edit(rec, y=y)


def _low_band(values):
    def make(rec):
        # a 1-25 Hz chirp passes modes 1-2 (3.0, 10.6 Hz): 4 structural parameters need 4
        return ident.record_plant(_truth(values), 2e-3, 5.0, ident.chirp(1.0, 1.0, 25.0, 5.0))
    return make


BAD_DATA = [
    ('too short', _short, [], '0.498 s of data is too short: at least'),
    ('zero input', lambda r: _edit(r, u=0 * r.u), [], 'every input is zero: nothing excites'),
    ('modes not excited', 'low', [], 'modes 3 and up are not excited'),
    ('clipped input', _clipped_input, [], 'input body_force is clipped at its limit 44.5'),
    ('saturated output', _saturated_output, [], 'output curvature_1 is saturated at'),
    ('nan', _nan, [], 'output curvature_2 is nan at sample 1234 (t = 2.468 s)'),
    ('gap', _gap, [], 'a gap of 0.004 s after t = 0.198 s'),
    ('wrong rate', lambda r: r, ['--rate', '1000'],
     "the samples come at 500 Hz, the config's observer.rate is 1000 Hz"),
    ('sensors in number', lambda r: _edit(r, y=r.y[:, :3], outputs=r.output_names[:3]), [],
     'the data has 3 outputs, the config 5 (beam.sensor_positions has 4 curvature sensors)'),
]


@pytest.mark.parametrize('case, edit, extra, line', BAD_DATA, ids=[c[0] for c in BAD_DATA])
def test_cli_every_bad_data_case_one_line_exit_2(tmp_path, values, matched, capsys, case,
                                                 edit, extra, line):
    """Issue 21.3: one specific line on stderr, exit 2, nothing on stdout, no file written."""
    rec = (_low_band(values) if edit == 'low' else edit)(matched)
    data = _csv(tmp_path, rec)
    out, plot = tmp_path / 'cal.yaml', tmp_path / 'report.png'
    overlay = tmp_path / 'physical.yaml'
    overlay.write_text('/**:\n  ros__parameters:\n    output_model: physical\n')
    rc = main(['identify', data, '--config', CONFIG, '--params-file', str(overlay), '-o',
               str(out), '--plot', str(plot), *extra])
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and line in err[0], (case, cap.err)
    assert err[0].startswith(f'beam-observer: error: {data}: ')
    assert 'Traceback' not in cap.err and cap.out == ''
    assert not out.exists() and not plot.exists()


@pytest.mark.parametrize('topic', ['inputs', 'outputs'])
def test_cli_bag_without_a_topic(tmp_path, matched, capsys, topic):
    """A bag without inputs or without outputs: named, exit 2, nothing written."""
    bag = str(tmp_path / 'rec')
    write_signals(bag, matched.t, matched.u, matched.y, matched.input_names,
                  matched.output_names, topics={topic: f'/other/{topic}'})
    out = tmp_path / 'cal.yaml'
    assert main(['identify', bag, '--config', CONFIG, '-o', str(out)]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and f'topic /beam/{topic} is not in the bag' in err[0], cap.err
    assert 'Traceback' not in cap.err and cap.out == '' and not out.exists()
