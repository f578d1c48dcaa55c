"""
The parameter schema: ranges, types, descriptors, ownership, the parameter table.

Every numeric parameter is driven to its extremes (0, tiny, huge, inf, nan,
a wrong type) at start-up and at run time; the cases are generated from
`SCHEMA`, so a new parameter is covered without editing this file.
"""

import math
import os
import subprocess
import sys

from beam_observer.config.settings import (
    coerce, FLOATS, owned, runtime_names, SCHEMA, Settings)
from beam_observer.config.table import readme_block, readme_table
from beam_observer.core.errors import ParameterError
from beam_observer.ros.controller_node import ControllerNode
from beam_observer.ros.monitor_node import MonitorNode
from beam_observer.ros.observer_node import ObserverNode
from beam_observer.ros.plant_node import PlantNode
from beam_observer.testing import parameters, Recorder, spin_until
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters, SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))


def _controller(parameter_overrides=(), **kwargs):
    """Build controller_node checked against the matched plant (none passes 100 lossless modes)."""
    return ControllerNode(parameter_overrides=parameters({'controller.check_modes': 4,
                                                          'observer.publish': 'sample'})
                          + list(parameter_overrides), **kwargs)


NODE_CLASSES = {'plant': PlantNode, 'observer': ObserverNode, 'monitor': MonitorNode,
                'controller': _controller}
NUMERIC = [p for p in SCHEMA if p.kind in (int, float, FLOATS)]
CANDIDATES = (0.0, 1e-300, -1e-300, 1e300, -1e300, math.inf, -math.inf, math.nan, 0.5)


def _both_nan(a, b):
    """Return True if `a` and `b` are both NaN (plant.beam.*: inherit), or lists of them."""
    a, b = np.ravel(a).astype(float), np.ravel(b).astype(float)
    return a.shape == b.shape and bool(np.all(np.isnan(a) & np.isnan(b)))


def _outside(p, x):
    """Return True if `x` is outside the stated range (read here, not from Param)."""
    if p.off is not None and (x == p.off or (math.isnan(p.off) and math.isnan(x))):
        return False           # the switch-off value (plant.beam.*: NaN, inherit beam.*)
    if not math.isfinite(x):
        return True
    if p.kind is int and x != int(x):
        return True
    lo, hi = p.low, p.high
    return ((lo is not None and (x < lo or (p.low_open and x == lo)))
            or (hi is not None and (x > hi or (p.high_open and x == hi))))


def _as_value(p, x):
    """Return the parameter value that puts number `x` into `p` (first element of a list)."""
    if p.kind is FLOATS:
        return [x] + [float(v) for v in p.default[1:]]
    return x


BAD = [(p, x) for p in NUMERIC for x in CANDIDATES if _outside(p, x)] + [
    (p, x) for p in NUMERIC if p.kind is int
    for x in (int(p.low) - 1, int(p.high) + 1, 2 ** 62, -2 ** 62) if _outside(p, x)]
WRONG_TYPE = [(p, v) for p in NUMERIC for v in ('x', True, [1.0, 'x'])]
EDGES = [(p, x) for p in NUMERIC
         for x in (p.low, p.high, p.off) if x is not None and not _outside(p, x)]


def _id(case):
    p, x = case
    return f'{p.name}={x!r}'


# -- the schema itself --------------------------------------------------------------------
def test_every_parameter_is_in_the_schema_once():
    """One entry per name: the sections are joined once (a second entry shadowed the first)."""
    names = [p.name for p in SCHEMA]
    assert sorted(names) == sorted(set(names))


def test_every_numeric_parameter_has_a_stated_finite_range():
    for p in NUMERIC:
        assert p.low is not None and p.high is not None, p.name
        assert math.isfinite(p.low) and math.isfinite(p.high) and p.low < p.high, p.name
        assert not _outside(p, p.default[0] if p.kind is FLOATS else p.default), p.name


def test_parameter_table_is_the_schema():
    """docs/parameters.md is generated (``python -m beam_observer.config.table PATH``)."""
    with open(os.path.join(ROOT, 'docs', 'parameters.md'), encoding='utf-8') as fh:
        text = fh.read()
    assert readme_block(text) == readme_table()
    for p in SCHEMA:
        assert f'| `{p.name}` |' in readme_table()


def test_runtime_sets_are_the_former_hand_written_ones():
    """The node's run-time sets, generated, equal the sets the nodes listed by hand before."""
    assert runtime_names('plant') == {
        'plant.input.kind', 'plant.input.channel', 'plant.input.amplitude',
        'plant.input.frequency', 'plant.input.frequency_end', 'plant.input.duration',
        'plant.input_limits', 'plant.command_timeout', 'plant.max_catch_up',
        'diagnostics.period', 'marker.rate'}
    assert runtime_names('observer') == {
        'observer.gains', 'observer.method', 'observer.predict_to_current_time',
        'observer.max_future', 'observer.sensor_timeout', 'observer.stale_behavior',
        'observer.reorder_window', 'observer.input_wait', 'diagnostics.period', 'marker.rate',
        'observer.kalman.measurement_sigma', 'observer.kalman.process_sigma',
        'observer.publish'}
    assert runtime_names('monitor') == {'monitor.log_period', 'diagnostics.period'}
    assert 'observer.rate' not in runtime_names('observer')      # 10.8


def test_old_positional_form_still_builds():
    from beam_observer.config.schema import ESTIMATION_NODES, Param
    p = Param('plant.example', 1.0, float, 'an example')
    assert p.owners == ('plant',) and not p.runtime and p.choices == ()
    q = Param('executor', 'single', str, 'executor', ('single', 'events'))
    # a name of no node: plant, observer and monitor (the controller declares what it reads)
    assert q.owners == ESTIMATION_NODES == ('plant', 'observer', 'monitor')


# -- one value: coerce (the CLI and the nodes) --------------------------------------------
@pytest.mark.parametrize('case', BAD + WRONG_TYPE, ids=_id)
def test_out_of_range_and_wrong_type_are_refused_naming_the_parameter(case):
    p, x = case
    value = x if isinstance(x, (str, bool, list)) else _as_value(p, x)
    with pytest.raises(ParameterError) as err:
        coerce(p.name, value)
    assert err.value.name == p.name
    with pytest.raises(ParameterError, match=p.name.replace('.', r'\.')):
        Settings({p.name: value})


@pytest.mark.parametrize('case', EDGES, ids=_id)
def test_range_edges_are_accepted_and_build_or_refuse_cleanly(case):
    """At its bounds a value builds the model, or a cross-parameter check refuses it."""
    p, x = case
    if p.name == 'modes' and x > 100:
        pytest.skip('1000 modes: built in test_the_largest_mode_count_builds')
    try:
        st = Settings({p.name: _as_value(p, x)})
        st.system(min(st['modes'], 8))
    except ParameterError as err:
        assert err.name.startswith(('beam.', 'plant.input', 'allow_', 'placement')) or \
            err.name == p.name, err


@pytest.mark.slow
def test_the_largest_mode_count_builds():
    system = Settings({'modes': 1000}).system()
    assert system.n_modes == 1000 and all(math.isfinite(w) for w in system.omega)


# -- in a node: start-up --------------------------------------------------------------------
ROS_WRONG_TYPE = [(p, v) for p in NUMERIC for v in ('x', True, ['a', 'b'])]
START_BAD = [(n, p, x) for p, x in BAD + ROS_WRONG_TYPE for n in p.owners]


@pytest.fixture(scope='module')
def context(ros_environment):
    ctx = rclpy.Context()
    ctx.init(domain_id=ros_environment)
    yield ctx
    ctx.try_shutdown()


@pytest.mark.parametrize('case', START_BAD, ids=lambda c: f'{c[0]}:{c[1].name}={c[2]!r}')
def test_node_start_with_a_bad_value_raises_parameter_error(context, case):
    node, p, x = case
    value = x if isinstance(x, (str, bool, list)) else _as_value(p, x)
    with pytest.raises(ParameterError) as err:
        NODE_CLASSES[node](context=context, namespace='bad',
                           parameter_overrides=parameters({'modes': 4, p.name: value}))
    assert err.value.name == p.name


START_EDGES = [(n, p, x) for p, x in EDGES for n in p.owners
               if not (p.name == 'modes' and x > 100)]


@pytest.mark.parametrize('case', START_EDGES, ids=lambda c: f'{c[0]}:{c[1].name}={c[2]!r}')
def test_node_starts_at_each_range_edge_or_refuses_cleanly(context, case):
    """Before: observer.rate 1e-300 ended in OverflowError; now every accepted value starts."""
    node_name, p, x = case
    value = _as_value(p, x)
    if p.name == 'plant.input.channel' and x > 0:
        value = 2
    try:
        node = NODE_CLASSES[node_name](context=context, namespace='edge',
                                       parameter_overrides=parameters({'modes': 4,
                                                                       p.name: value}))
    except ParameterError as err:      # a check across parameters (e.g. l0 beyond l)
        assert err.name != 'modes', err
        return
    try:
        got = node.settings[p.name]
        assert got == value or _both_nan(got, value), (got, value)
        node.publish_diagnostics()
    finally:
        node.destroy_node()


def test_each_node_declares_only_its_own_parameters(context):
    nodes = {name: cls(context=context, namespace='own',
                       parameter_overrides=parameters({'modes': 4}))
             for name, cls in NODE_CLASSES.items()}
    try:
        for name, node in nodes.items():
            mine = {p.name for p in owned(name)}
            # besides rclpy's standard QoS overrides of the hot topics (test_qos_overrides)
            declared = {n for n in node._parameters if not n.startswith('qos_overrides.')}
            declared -= {'use_sim_time', 'start_type_description_service'}
            assert declared == mine, name
        assert not nodes['monitor'].has_parameter('observer.gains')
        assert not nodes['plant'].has_parameter('observer.gains')
    finally:
        for node in nodes.values():
            node.destroy_node()


def test_yaml_integers_for_floats_are_accepted_and_keep_the_float_type(context, tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    modes: 4\n    observer:\n      rate: 500\n'
                    '      gains: [1, 2, 3, 4, 5]\n')
    node = ObserverNode(context=context, namespace='yaml',
                        cli_args=['--ros-args', '--params-file', str(path)])
    try:
        assert node.settings['observer.rate'] == 500.0
        assert node.get_parameter('observer.rate').type_ == Parameter.Type.DOUBLE
        assert node.get_parameter('observer.gains').type_ == Parameter.Type.DOUBLE_ARRAY
        assert list(node.get_parameter('observer.gains').value) == [1.0, 2.0, 3.0, 4.0, 5.0]
        assert node.estimator.observer.dt == pytest.approx(2e-3)
    finally:
        node.destroy_node()


def _run_executable(module, *ros_args):
    env = dict(os.environ, ROS_DOMAIN_ID=str(os.environ.get('BEAM_OBSERVER_TEST_DOMAIN', 22)))
    return subprocess.run([sys.executable, '-m', module, '--ros-args', *ros_args],
                          capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.parametrize('module, arg, name', [
    ('beam_observer.ros.observer_node', 'observer.rate:=1e-300', 'observer.rate'),
    ('beam_observer.ros.plant_node', 'plant.real_time_factor:=1e-300', 'plant.real_time_factor'),
])
def test_the_executable_exits_2_with_one_line(module, arg, name):
    """Before: OverflowError, exit status 1 and a traceback."""
    proc = _run_executable(module, '-p', arg)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and name in lines[0] and 'Traceback' not in proc.stderr, proc.stderr


# -- in a node: run time ------------------------------------------------------------------
# (run time in that node: the controller reads other nodes' parameters read-only)
RUN_BAD = [(n, p, x) for p, x in BAD for n in p.owners if p.name in runtime_names(n)]
RUN_EDGES = [(n, p, x) for p, x in EDGES for n in p.owners if p.name in runtime_names(n)]


@pytest.fixture(scope='module')
def nodes(context):
    made = {name: cls(context=context, namespace='rt',
                      parameter_overrides=parameters({'modes': 4}))
            for name, cls in NODE_CLASSES.items()}
    executor = SingleThreadedExecutor(context=context)
    for node in made.values():
        executor.add_node(node)
    made['executor'] = executor
    yield made
    executor.shutdown()
    for name in NODE_CLASSES:
        made[name].destroy_node()


@pytest.mark.parametrize('case', RUN_BAD, ids=lambda c: f'{c[0]}:{c[1].name}={c[2]!r}')
def test_run_time_bad_value_is_refused_and_the_old_value_kept(nodes, case):
    node_name, p, x = case
    node = nodes[node_name]
    before = node.settings[p.name]
    old = node.get_parameter(p.name).value
    result = node.set_parameters([Parameter(p.name, value=_as_value(p, x))])[0]
    assert not result.successful and result.reason.startswith(f'{p.name} = '), result.reason
    assert 'expected' in result.reason
    assert node.settings[p.name] == before
    new = node.get_parameter(p.name).value
    assert (list(new) if p.kind is FLOATS else new) == (list(old) if p.kind is FLOATS else old)


@pytest.mark.parametrize('case', RUN_EDGES, ids=lambda c: f'{c[0]}:{c[1].name}={c[2]!r}')
def test_run_time_edge_value_is_applied_and_the_node_keeps_running(nodes, case):
    """Each bound is accepted (or refused by a cross check) and nothing overflows after."""
    node_name, p, x = case
    node = nodes[node_name]
    before = node.settings[p.name]
    value = _as_value(p, x)
    if p.name == 'plant.input.channel' and x > 0:
        value = 2
    try:
        result = node.set_parameters([Parameter(p.name, value=value)])[0]
        if result.successful:
            assert node.settings[p.name] == value
        else:
            assert p.name in result.reason, result.reason
        nodes['executor'].spin_once(timeout_sec=0.01)    # timers and publishing go on
        node.publish_diagnostics()
        if node_name == 'observer':
            obs = node.estimator.observer
            node._publish_estimate(10**9, obs.xi, obs.eta, 'corrected')
            node._publish_estimate(2 * 10**9, obs.xi, obs.eta, 'corrected')
            node.estimator.advance(3 * 10**9)
    finally:
        node.set_parameters([Parameter(p.name, value=_as_value(p, before) if p.kind is not
                                       FLOATS else before)])


RUN_WRONG_TYPE = [(n, p, v) for p, v in ROS_WRONG_TYPE for n in p.owners
                  if p.name in runtime_names(n)]


@pytest.mark.parametrize('case', RUN_WRONG_TYPE, ids=lambda c: f'{c[0]}:{c[1].name}={c[2]!r}')
def test_run_time_wrong_type_is_refused_and_the_type_kept(nodes, case):
    node_name, p, value = case
    node = nodes[node_name]
    old_type = node.describe_parameter(p.name).type
    old = node.get_parameter(p.name).value
    result = node.set_parameters([Parameter(p.name, value=value)])[0]
    # before: rclpy's 'Wrong parameter type' (no name), or with dynamic typing the type changed
    assert not result.successful and result.reason.startswith(f'{p.name} = '), result.reason
    assert node.describe_parameter(p.name).type == old_type
    assert not node.describe_parameter(p.name).dynamic_typing
    new = node.get_parameter(p.name).value
    assert (list(new) if p.kind is FLOATS else new) == (list(old) if p.kind is FLOATS else old)


# -- 10.5: types through the real parameter service -----------------------------------
def _call(node, executor, srv_type, service, request):
    client = node.create_client(srv_type, service)
    try:
        assert spin_until(executor, client.service_is_ready, 10)
        future = client.call_async(request)
        assert spin_until(executor, future.done, 10)
        return future.result()
    finally:
        node.destroy_client(client)


def test_set_parameters_service_converts_integers_and_keeps_types(nodes, context):
    """ros2 param set observer.gains "[1, 2, 3, 4, 5]", then "hello": types stay."""
    obs, executor = nodes['observer'], nodes['executor']
    probe = rclpy.create_node('probe_types', context=context)
    executor.add_node(probe)
    name = obs.get_fully_qualified_name()
    try:
        ints = Parameter('observer.gains', value=[1, 2, 3, 4, 5])
        assert ints.type_ == Parameter.Type.INTEGER_ARRAY
        res = _call(probe, executor, SetParameters, f'{name}/set_parameters',
                    SetParameters.Request(parameters=[ints.to_parameter_msg()]))
        assert res.results[0].successful, res.results[0].reason
        got = obs.get_parameter('observer.gains')
        assert got.type_ == Parameter.Type.DOUBLE_ARRAY
        assert list(got.value) == [1.0, 2.0, 3.0, 4.0, 5.0]
        assert list(obs.estimator.observer.gamma) == [1.0, 2.0, 3.0, 4.0, 5.0]
        res = _call(probe, executor, SetParameters, f'{name}/set_parameters',
                    SetParameters.Request(parameters=[
                        Parameter('observer.gains', value='hello').to_parameter_msg(),
                        Parameter('observer.sensor_timeout', value=1).to_parameter_msg()]))
        assert not res.results[0].successful
        assert res.results[0].reason == ("observer.gains = 'hello': expected a list of "
                                         'numbers, each in 1e-06 .. 1e+06')
        assert res.results[1].successful      # an integer for a float: converted
        assert obs.get_parameter('observer.sensor_timeout').type_ == Parameter.Type.DOUBLE
        res = _call(probe, executor, SetParameters, f'{name}/set_parameters',
                    SetParameters.Request(parameters=[Parameter(
                        'observer.kalman.measurement_sigma', value=0.01).to_parameter_msg()]))
        assert res.results[0].successful      # one number for a list: a list of one
        got = obs.get_parameter('observer.kalman.measurement_sigma')
        assert got.type_ == Parameter.Type.DOUBLE_ARRAY and list(got.value) == [0.01]
        desc = _call(probe, executor, DescribeParameters, f'{name}/describe_parameters',
                     DescribeParameters.Request(names=['observer.gains', 'observer.rate',
                                                       'modes', 'observer.sensor_timeout']))
        gains, rate, modes, timeout = desc.descriptors
        assert gains.type == ParameterType.PARAMETER_DOUBLE_ARRAY and not gains.dynamic_typing
        assert list(obs.get_parameter('observer.gains').value) == [1.0, 2.0, 3.0, 4.0, 5.0]
        assert rate.read_only and rate.floating_point_range[0].from_value == 1.0
        assert rate.floating_point_range[0].to_value == 1e5 and '[Hz]' in rate.description
        assert modes.read_only and modes.integer_range[0].to_value == 1000
        assert not timeout.read_only and timeout.floating_point_range[0].from_value == 1e-3
        res = _call(probe, executor, SetParameters, f'{name}/set_parameters',
                    SetParameters.Request(parameters=[
                        Parameter('observer.rate', value=500.0).to_parameter_msg()]))
        assert not res.results[0].successful and 'read-only' in res.results[0].reason
    finally:
        obs.set_parameters([Parameter('observer.gains', value=[6.0] * 5),
                            Parameter('observer.sensor_timeout', value=0.1),
                            Parameter('observer.kalman.measurement_sigma', value=[1e-3])])
        executor.remove_node(probe)
        probe.destroy_node()


# -- 9.9: diagnostics.period applies in the plant and the monitor ------------------------
@pytest.mark.parametrize('node_name', ['plant', 'monitor'])
def test_diagnostics_period_change_is_applied(nodes, context, node_name):
    """Before: the change was accepted and ignored (still one message per second)."""
    node, executor = nodes[node_name], nodes['executor']
    probe = rclpy.create_node(f'probe_diag_{node_name}', context=context)
    executor.add_node(probe)
    mine = node.get_fully_qualified_name()
    rec = Recorder(probe, '/diagnostics', DiagnosticArray, 100,
                   transform=lambda m: any(s.name.startswith(mine) for s in m.status))
    try:
        assert node.set_parameters([Parameter('diagnostics.period', value=0.05)])[0].successful
        assert node.diag_timer.timer_period_ns == 50_000_000
        assert spin_until(executor, lambda: sum(rec) > 0, 10)     # discovery
        start = sum(rec)
        spin_until(executor, lambda: False, 2.0)
        assert sum(rec) - start >= 10, sum(rec) - start   # 40 in 2 s (2 before)
    finally:
        node.set_parameters([Parameter('diagnostics.period', value=1.0)])
        executor.remove_node(probe)
        probe.destroy_node()


# -- 9.9: the kalman refusal names the parameter that was set -----------------------------
def test_kalman_refusal_names_measurement_sigma(context):
    node = ObserverNode(context=context, namespace='kal', parameter_overrides=parameters(
        {'modes': 6, 'observer.method': 'kalman'}))
    try:
        res = node.set_parameters([Parameter('observer.kalman.measurement_sigma',
                                             value=[1e-9])])[0]
        assert not res.successful
        assert res.reason.startswith('observer.kalman.measurement_sigma = [1e-09]'), res.reason
        assert node.settings['observer.kalman.measurement_sigma'] == [1e-3]
    finally:
        node.destroy_node()


def test_refusals_echo_at_most_a_few_hundred_characters(nodes):
    obs = nodes['observer']
    for name, value in (('observer.gains', 'x' * 1_000_000),
                        ('observer.method', 'y' * 1_000_000),
                        ('observer.gains', [1e300] * 100_000),
                        ('observer.gains', [6.0] * 100_000)):
        result = obs.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and result.reason.startswith(name)
        assert len(result.reason) < 400, len(result.reason)


def test_subscribed_keeps_a_yes_for_its_period_and_never_a_no(monkeypatch):
    """`Subscribed`: a "no" is asked again at every call, a "yes" reused for `period` s."""
    from beam_observer.ros import params

    class Publisher:
        def __init__(self):
            self.n, self.asked = 0, 0

        def get_subscription_count(self):
            self.asked += 1
            return self.n

    now = [100.0]
    monkeypatch.setattr(params.time, 'monotonic', lambda: now[0])
    pub = Publisher()
    sub = params.Subscribed(pub, period=0.2)
    assert not sub() and not sub() and pub.asked == 2     # a "no": asked every time
    pub.n = 1                                             # a subscriber joins
    assert sub() and pub.asked == 3                       # seen at the very next call
    for _ in range(5):
        assert sub()
    assert pub.asked == 3                                 # the "yes" reused
    pub.n = 0                                             # it leaves
    now[0] += 0.19
    assert sub() and pub.asked == 3                       # still within the period
    now[0] += 0.02
    assert not sub() and pub.asked == 4                   # noticed after the period
