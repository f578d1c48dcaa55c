"""
The controller's command policy and design without ROS (`beam_observer.core.command_policy`).

Time is injected: the node clock in nanoseconds, a monotonic wall clock in
seconds.  The gain is a small hand-made K, so the expected command
``u = -K zbar`` is computed by hand here, not by the code under test.
"""

from beam_observer.core.command_policy import (
    CommandPolicy, ControllerDesign, LIMIT_MIN, LOG_THROTTLE, mode_weight_vector, NS,
    per_input_values, WALL_STALE)
from beam_observer.core.errors import ParameterError
import numpy as np
import pytest

H = 1e-3                          # sample period (s)
H_NS = 1_000_000
# two modes (z = xi_1, xi_2, eta_1, eta_2), two inputs
K = np.array([[1.0, 0.0, 2.0, 0.0],
              [0.0, -3.0, 0.0, 0.5]])
XI, ETA = np.array([0.1, 0.2]), np.array([0.3, -0.4])
U = -np.array([0.1 + 0.6, -0.6 - 0.2])      # -K z by hand: [-0.7, 0.8]
T0 = 10 * NS


def _policy(**kw):
    args = {'limits': [5.0, 5.0], 'estimate_timeout': 0.05, 'max_delay': 2, 'enabled': True}
    args.update(kw)
    return CommandPolicy(K, H, **args)


def _feed(policy, k, age_ns=0, status='corrected', wall=None, xi=XI, eta=ETA):
    """Estimate number k (stamp T0 + k h), answered with the clock `age_ns` after it."""
    stamp = T0 + k * H_NS
    return policy.step(stamp, status, xi, eta, stamp + age_ns, k * H if wall is None else wall)


def test_a_fresh_estimate_gets_minus_k_zbar_stamped_with_its_stamp():
    p = _policy()
    s = _feed(p, 0)
    assert s.status == 'command'
    stamp, u, frame = s.command
    assert stamp == T0 and frame == 'command'
    np.testing.assert_allclose(u, U, rtol=0, atol=1e-15)
    assert p.active and p.commands == 1 and p.estimates == 1 and p.clipped == 0
    assert any('commanding u = -K zbar' in text for _, text in s.logs)
    # the second is answered without a new "commanding" line
    s = _feed(p, 1)
    assert s.status == 'command' and not s.logs and p.commands == 2


def test_commands_are_clipped_per_input_to_the_smaller_limit_and_counted():
    p = _policy(limits=[0.5, 10.0], plant_limits=[10.0, 0.25])
    assert p.limits.tolist() == [0.5, 0.25]
    s = _feed(p, 0)
    np.testing.assert_array_equal(s.command[1], [-0.5, 0.25])
    assert p.clipped == 1 and p.take_period()['clipped'] == 1
    assert p.take_period()['clipped'] == 0          # reset by the period
    p.set_limits(plant_limits=[10.0, 10.0])
    assert p.limits.tolist() == [0.5, 10.0]
    np.testing.assert_allclose(_feed(p, 1).command[1], [-0.5, 0.8])
    with pytest.raises(ValueError, match='controller.limits'):
        p.set_limits([0.0, 1.0])
    with pytest.raises(ValueError, match='plant.input_limits'):
        p.set_limits(plant_limits=[np.nan, 1.0])
    assert p.limits.tolist() == [0.5, 10.0]         # a refused change changes nothing


def test_going_stale_commands_zero_once_then_nothing_until_fresh():
    p = _policy()
    _feed(p, 0)
    # status not corrected/predicted: zero once
    s = _feed(p, 1, status='stale')
    assert s.status == 'stale' and s.command[2] == 'zero: stale'
    assert not np.any(s.command[1]) and s.command[0] == T0 + H_NS
    assert p.zeros_sent == 1 and p.stale_events == 1 and not p.active
    assert [lvl for lvl, _ in s.logs] == ['warning']
    # stale again: nothing published, nothing logged
    s = _feed(p, 2, status='stale')
    assert s.command is None and not s.logs and p.zeros_sent == 1 and p.stale_events == 1
    # too old for controller.estimate_timeout: also stale, also nothing more
    s = _feed(p, 3, age_ns=int(0.06 * NS))
    assert s.status == 'stale' and s.command is None
    # a fresh one: commanding again, and it says from what
    s = _feed(p, 4)
    assert s.status == 'command' and p.active
    assert any('was: stale' in text for _, text in s.logs)


def test_stale_before_any_command_sends_no_zero():
    p = _policy()
    s = _feed(p, 0, status='stale')
    assert s.command is None and p.zeros_sent == 0 and not p.active


def test_late_commands_are_replaced_by_zero_once_and_counted():
    """``d = floor(lag / h) + 1`` periods; max_delay 2: lag 1.5 h is timely, 2 h late."""
    p = _policy()
    assert _feed(p, 0, age_ns=int(1.5 * H_NS)).status == 'command'
    assert p.max_periods == 2 and p.behind == 1
    s = _feed(p, 1, age_ns=2 * H_NS)
    assert s.status == 'late' and s.command[2] == 'zero: late' and not np.any(s.command[1])
    assert p.late == 1 and p.zeros_sent == 1
    s = _feed(p, 2, age_ns=5 * H_NS)
    assert s.status == 'late' and s.command is None and p.late == 2 and p.zeros_sent == 1
    assert p.take_period() == {'clipped': 0, 'late': 2, 'behind': 1, 'commands': 1}
    assert _feed(p, 3).status == 'command'


def test_disabling_commands_zero_once_and_enabling_resumes():
    p = _policy()
    _feed(p, 0)
    s = p.set_enabled(False)
    assert s.command[2] == 'zero: disabled' and p.zeros_sent == 1
    assert p.set_enabled(False).command is None                 # already off
    s = _feed(p, 1)
    assert s.status == 'disabled' and s.command is None and p.commands == 1
    assert p.set_enabled(True).status == 'enabled'
    assert _feed(p, 2).status == 'command' and p.commands == 2


def test_halting_commands_zero_once_and_the_next_fresh_estimate_resumes():
    # the lifecycle's deactivate, shutdown or error: the plant holds the last command
    p = _policy()
    assert _policy().halt().command is None          # nothing commanded yet: no zero
    _feed(p, 0)
    s = p.halt()
    stamp, u, frame = s.command
    assert frame == 'zero: inactive' and not np.any(u) and p.zeros_sent == 1
    assert not p.active and p.stop_reason == 'inactive'
    assert p.halt().command is None and p.zeros_sent == 1      # once
    s = _feed(p, 1)
    assert s.command[2] == 'command' and p.active
    np.testing.assert_allclose(s.command[1], U, rtol=0, atol=1e-15)


def test_repeated_warnings_are_throttled_per_kind():
    p = _policy()
    logged = []
    for i in range(10):
        logged += p.reject('wrong names', wall=i * LOG_THROTTLE / 4).logs
    assert p.rejected == 10 and len(logged) == 3                # at 0, 1.0 and 2.0 x throttle
    assert p.warn('other', 'x', wall=0.1).logs == [('warning', 'x')]


def test_a_stream_that_stops_is_stale_on_the_wall_clock():
    p = _policy(estimate_timeout=0.05)
    _feed(p, 0, wall=100.0)
    assert p.check(T0, 100.0 + 0.5 * WALL_STALE).command is None
    s = p.check(T0, 100.0 + 1.01 * WALL_STALE)
    assert s.command[2] == 'zero: stale' and 'wall seconds' in s.logs[0][1]
    fresh, text = p.freshness(T0, 100.0 + 2 * WALL_STALE)
    assert not fresh


def test_per_input_broadcast_one_two_or_all():
    assert per_input_values([2.0], 3).tolist() == [2.0] * 3
    assert per_input_values([2.0, 0.5], 4).tolist() == [2.0, 0.5, 0.5, 0.5]
    assert per_input_values([2.0, 0.5], 2).tolist() == [2.0, 0.5]
    assert per_input_values([1.0, 2.0, 3.0], 3).tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match='3 values for 4 inputs'):
        per_input_values([1.0, 2.0, 3.0], 4)
    assert mode_weight_vector([5.0, 1.0], 4).tolist() == [5.0, 1.0, 0.0, 0.0]
    assert mode_weight_vector([3.0], 3).tolist() == [3.0] * 3


def test_the_settings_broadcast_is_the_policy_one():
    from beam_observer.config.settings import controller_limits, input_limits, Settings
    st = Settings({'controller.limits': [20.0, 0.1], 'plant.input_limits': [30.0, 0.2],
                   'observer.publish': 'sample'}, node='controller')
    n = st.n_inputs
    assert controller_limits(st).tolist() == per_input_values([20.0, 0.1], n).tolist()
    assert input_limits(st).tolist() == per_input_values([30.0, 0.2], n).tolist()


def test_design_refuses_a_destabilising_weight_naming_the_parameter():
    from beam_observer.config.settings import Settings
    lone = {'modes': 4, 'controller.check_modes': 4, 'controller.mode_weights': [1e3],
            'controller.input_weights': [1.0, 100.0], 'observer.publish': 'sample',
            'controller.max_delay': 1}
    design = ControllerDesign.from_settings(Settings(lone, node='controller'))
    assert design.gain.shape == (design.system.n_inputs, 8)
    assert design.report.stable and 'spectral abscissa' in design.verdict()
    with pytest.raises(ParameterError, match=r'controller\.mode_weights'):
        ControllerDesign.from_settings(Settings({**lone, 'modes': 6, 'controller.check_modes': 100,
                                                 'controller.mode_weights': [1e8]},
                                                node='controller'))


# -- issue 19.9: once, in stamp order; not from the future; limits that mean something ------
def test_each_estimate_is_answered_at_most_once_and_in_stamp_order():
    p = _policy()
    answered, newest = [], 0
    for k in (0, 1, 5, 3, 5, 4, 6, 2, 7):
        newest = max(newest, k)             # the clock moves on with the newest estimate
        s = p.step(T0 + k * H_NS, 'corrected', XI, ETA, T0 + newest * H_NS, float(k))
        if s.command is not None:
            answered.append(k)
        else:
            assert s.status == 'out_of_order'
    assert answered == [0, 1, 5, 6, 7]          # 3, 5 again, 4 and 2 not commanded
    assert p.out_of_order == 4 and p.commands == 5 and p.estimates == 9
    assert p.zeros_sent == 0 and p.active        # an old one stops nothing either


def test_an_estimate_from_the_future_is_stale_and_does_not_hold_back_the_next():
    """Stamped 1.9 s ahead with estimate_timeout 2 s: stale, zero once, counted."""
    p = _policy(estimate_timeout=2.0)
    _feed(p, 0)
    s = _feed(p, 1, age_ns=-int(1.9 * NS))
    assert s.status == 'future' and s.command[2] == 'zero: stale' and p.future == 1
    assert not p.active and p.zeros_sent == 1 and p.stale_events == 1
    # the timely estimate after it (an earlier stamp than the future one) is commanded
    s = _feed(p, 2)
    assert s.status == 'command' and p.active
    # within the tolerance (controller.max_delay = 2 periods, what the check covers): fresh
    assert p.future_tolerance_ns == 2 * H_NS
    assert _feed(p, 3, age_ns=-2 * H_NS).status == 'command'
    assert _feed(p, 4, age_ns=-2 * H_NS - 1).status == 'future'
    p.max_delay = 3                                     # (a run-time change) follows
    assert _feed(p, 5, age_ns=-3 * H_NS).status == 'command'
    assert _policy(future_tolerance=0.0).future_tolerance_ns == 0


def test_a_clock_that_went_back_past_the_last_stamp_starts_afresh():
    p = _policy()
    _feed(p, 1000)
    # the clock (and the stamps) back to T0: a replay restarted, not an old estimate
    assert _feed(p, 0).status == 'command' and p.out_of_order == 0


@pytest.mark.parametrize('limits', [[1e-320], [1e-7, 0.1], [0.0]])
def test_limits_below_the_lower_bound_are_refused(limits):
    from beam_observer.config.settings import coerce, Settings
    with pytest.raises(ParameterError, match=r'controller\.limits'):
        coerce('controller.limits', limits)
    with pytest.raises(ParameterError, match=r'controller\.limits'):
        Settings({'controller.limits': limits, 'observer.publish': 'sample'}, node='controller')
    with pytest.raises(ValueError, match=r'controller\.limits'):
        _policy(limits=per_input_values(limits, 2))
    assert coerce('controller.limits', [LIMIT_MIN]) == [LIMIT_MIN]


# -- issue 23.10: never a negative age ---------------------------------------------------
def test_no_log_or_status_says_a_negative_age():
    """At start the clocks may disagree: "-0.107 s old" becomes "stamped 0.107 s ahead"."""
    import re
    p = _policy(estimate_timeout=2.0)
    texts = []
    for k, age in enumerate((-0.107, -1.9, 0.0, -0.0004, 3.0, -2.5)):
        s = _feed(p, 10 * k, age_ns=int(age * NS), wall=0.001 * k)
        texts += [text for _, text in s.logs]
        texts.append(p.freshness(T0 + 10 * k * H_NS + int(age * NS), 0.001 * k)[1])
    texts.append(p.freshness(T0 - int(0.5 * NS), 0.1)[1])
    negative = re.compile(r'-\d[\d.e+-]*\s*m?s old')
    assert not [t for t in texts if negative.search(t)], texts
    assert any('stamped 0.107 s ahead of the node clock' in t for t in texts), texts
    assert any('ms ahead of the node clock' in t for t in texts), texts     # fresh, 0.4 ms
    assert p.age_text(-int(0.107 * NS)) == 'stamped 0.107 s ahead of the node clock'
    assert p.age_text(int(0.25 * NS)) == '0.250 s old'


def test_the_node_shows_every_counter_its_readers_use():
    """bench_control_live and test_controller_loop read these off the node."""
    import ast
    import os
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    src = open(os.path.join(root, 'beam_observer', 'ros', 'controller_node.py')).read()
    face = next(ast.literal_eval(n.value) for n in ast.walk(ast.parse(src))
                if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', '') == '_POLICY_FACE')
    p = _policy()
    for name in ('estimates', 'commands', 'zeros_sent', 'behind', 'late', 'max_periods',
                 'lag_sum_ns', 'max_lag_ns', 'stale_events', 'clipped', 'rejected',
                 'out_of_order', 'future'):
        assert name in face and hasattr(p, name), name
