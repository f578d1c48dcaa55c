"""
The observer node's rules without ROS: settings changes and the status report.

`beam_observer.core.reconfigure.prepare_settings` checks everything first
and changes nothing on a refusal; `beam_observer.core.status` holds the
``/diagnostics`` rules (the 10 s after a reset, rejected messages and input
gaps, the worst check) as functions of plain values.
"""

from types import SimpleNamespace

from beam_observer.config.settings import Settings
from beam_observer.core.errors import ParameterError
from beam_observer.core.estimator import make_observer, NS, StreamingEstimator, SwitchRefused
from beam_observer.core.reconfigure import prepare_settings
from beam_observer.core.status import (
    checks_status, ERROR, inputs_status, observer_statuses, OK, RECENT_RESET, rejected_status,
    STALE, WARN)
import numpy as np
import pytest

BASE = {'modes': 4}


def _rig(**values):
    st = Settings({**BASE, **values}, 'observer')
    system = st.system()
    est = StreamingEstimator.from_settings(make_observer(system, st), st)
    return st, system, est


def _feed(est, system, n):
    """Fold in `n` samples at the nominal rate (zero input)."""
    dt_ns = int(round(est.observer.dt * NS))
    y = np.zeros(system.n_outputs)
    for k in range(n):
        est.add_output(k * dt_ns, y, k * dt_ns)
        est.tick(k * dt_ns + 1, 0.0)
    return est


def test_new_gains_are_checked_then_applied_in_one_call():
    st, system, est = _rig()
    new = Settings({**BASE, 'observer.gains': [2.0] * 5, 'observer.reorder_window': 0.01},
                   'observer')
    apply = prepare_settings(est, system, new, st)
    assert list(est.observer.gamma) == list(st.gains)          # nothing changed yet
    assert est.reorder_window_ns == int(st['observer.reorder_window'] * NS)
    apply()
    assert list(est.observer.gamma) == [2.0] * 5 and est.reorder_window_ns == 10_000_000


def test_gains_refused_by_the_observer_change_nothing():
    """Gains of the wrong count (what `Settings` alone cannot see): refused before any swap."""
    st, system, est = _rig()
    bad = _Mapping(st.values, np.array([2.0] * 3))
    with pytest.raises(ParameterError, match='gains'):
        prepare_settings(est, system, bad, st)
    assert list(est.observer.gamma) == list(st.gains)


def test_a_switch_before_the_kalman_dwell_is_refused_and_changes_nothing():
    """Kalman -> sampled: refused until the dwell is folded in, then the state carries over."""
    st, system, est = _rig(**{'observer.method': 'kalman'})
    kalman = est.observer
    assert kalman.dwell > 0
    _feed(est, system, 20)
    state, folded = kalman.state.copy(), est.folded_since_switch
    assert 0 < folded < kalman.dwell
    new = Settings({**BASE, 'observer.method': 'sampled'}, 'observer')
    with pytest.raises(SwitchRefused, match='observer.method'):
        prepare_settings(est, system, new, st)
    assert est.observer is kalman and np.array_equal(kalman.state, state)
    assert est.folded_since_switch == folded
    est.folded_since_switch = kalman.dwell          # as if the dwell had been run
    apply = prepare_settings(est, system, new, st)
    assert est.observer is kalman
    apply()
    assert est.observer.method == 'sampled' and np.array_equal(est.observer.state, state)
    assert est.folded_since_switch == 0


def test_a_timing_rule_out_of_range_is_refused_before_the_observer_is_built():
    """max_future beyond 1e6 s with a method change: the timing refusal comes first."""
    st, system, est = _rig()
    observer = est.observer
    new = _Mapping({**st.values, 'observer.method': 'zoh', 'observer.max_future': 2e6},
                   st.gains)
    with pytest.raises(ParameterError, match='max_future'):
        prepare_settings(est, system, new, st)
    assert est.observer is observer and est.max_future_ns == int(st['observer.max_future'] * NS)


class _Mapping:
    """Settings-like values that `Settings` itself would refuse (to reach the core's check)."""

    def __init__(self, values, gains):
        self.values, self.gains = values, gains

    def __getitem__(self, name):
        return self.values[name]


def _estimator_counters(**kw):
    base = {'stale_action': lambda: 'open-loop prediction', 'reset_count': 0,
            'last_reset': '', 'last_reset_wall': None, 'skipped_duplicates': 0, 'input_gaps': 0}
    base.update(kw)
    return SimpleNamespace(**base)


@pytest.mark.parametrize('ago, level', [(RECENT_RESET - 0.1, WARN), (RECENT_RESET + 0.1, OK)])
def test_a_reset_keeps_the_inputs_status_warn_for_ten_seconds(ago, level):
    est = _estimator_counters(reset_count=2, last_reset='clock jumped back', last_reset_wall=50.0)
    got, message = inputs_status(est, False, 0.01, 1.0, 50.0 + ago)
    assert RECENT_RESET == 10.0
    assert got == level and message == 'outputs flowing; 2 resets, last: clock jumped back'


def test_rejected_messages_and_input_gaps_warn_and_are_counted():
    est = _estimator_counters()
    assert rejected_status({}, '', est) == (
        OK, '0 messages rejected', {'duplicates_skipped': 0, 'input_gaps': 0})
    est.input_gaps = 3
    level, message, values = rejected_status({('outputs', 'nan'): 2}, 'outputs: nan: y', est)
    assert level == WARN and values == {'outputs.nan': 2, 'duplicates_skipped': 0,
                                        'input_gaps': 3}
    assert message.startswith('2 messages rejected; last: outputs: nan: y; 3 outputs used')


def test_the_checks_status_is_the_worst_check():
    check = SimpleNamespace
    ok, warn, error = (check(name=n, level=n, message=f'{n} text') for n in ('ok', 'warn',
                                                                             'error'))
    assert checks_status([ok])[0] == OK
    assert checks_status([ok, warn])[0] == WARN
    assert checks_status([warn, error, ok]) == (ERROR, 'warn: warn; error: error; ok: ok',
                                                {'warn': 'warn text', 'error': 'error text',
                                                 'ok': 'ok text'})


def test_the_observer_report_of_a_fresh_estimator():
    """Before any update: the rate is STALE (no tick), the inputs WARN (nothing published)."""
    st, system, est = _rig()
    report = observer_statuses(est, st, 0, 0.0, (float('nan'), float('nan')), 0, False, None,
                               None, {}, '', [SimpleNamespace(name='c', level='ok',
                                                              message='fine')])
    assert [r[0] for r in report] == ['rate', 'inputs', 'estimate', 'queues', 'rejected',
                                      'checks']
    levels = {name: level for name, level, _, _ in report}
    assert levels == {'rate': STALE, 'inputs': WARN, 'estimate': OK, 'queues': OK,
                      'rejected': OK, 'checks': OK}
    assert report[1][3]['last_published'] == 'nothing'
