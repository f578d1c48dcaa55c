"""
The launch file's decisions, without launch (issue 23.5, 23.6): `beam_observer.config.launching`.

A bad ``params_file`` stops the launch at once with one line (it used to be
ignored: the nodes ran on their built-in defaults); ``controller:=true`` gives
the observer, the controller and the plant what the controller needs with the
shipped ``config/beam.yaml``.
"""

import os

from beam_observer.config.launching import (
    ARGUMENTS, composed_exit_note, CONTROLLER_DAMPING, controller_exit_note, launch_plan,
    LaunchArgumentError, node_prefix, write_composed_parameters)
from beam_observer.config.settings import load_parameter_file, Settings
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')


def _arguments(**given):
    """Return the launch configurations as ``ros2 launch`` fills them from the defaults."""
    out = {name: default for name, default, _ in ARGUMENTS}
    out['params_file'] = CONFIG
    out.update(given)
    if out['publish_clock'] is None:
        out['publish_clock'] = out['use_sim_time']
    return out


def _one_line(err, *words):
    text = str(err.value)
    assert '\n' not in text and len(text) < 300, text
    for word in words:
        assert word in text, text
    return text


@pytest.mark.parametrize('content, words', [
    (None, ('params_file:=', 'missing.yaml', 'readable file', 'No such file')),
    ('/**:\n  ros__parameters:\n    modes: [16\n', ('params_file:=', 'valid YAML', 'line')),
    ('just a string\n', ('params_file:=', 'a mapping of node names')),
    ('/**:\n  parameters:\n    modes: 16\n',
     ('params_file:=', 'block /**', 'ros__parameters')),
])
def test_a_params_file_that_is_missing_or_does_not_parse_stops_the_launch(tmp_path, content,
                                                                          words):
    path = tmp_path / 'missing.yaml'
    if content is not None:
        path.write_text(content)
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(params_file=str(path)))
    _one_line(err, *words)


def test_the_path_is_shown_on_one_line_escaped_and_cut(tmp_path):
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(params_file=str(tmp_path / ('x\n[ERROR] forged' + 'y' * 400))))
    text = _one_line(err, 'params_file:=', '\\n[ERROR] forged')
    assert text.count('y') < 250


def test_an_empty_params_file_argument_is_refused():
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(params_file=''))
    _one_line(err, 'params_file:= is empty')


@pytest.mark.parametrize('name', ['use_sim_time', 'publish_clock', 'controller', 'composed'])
def test_flags_are_true_or_false(name):
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(**{name: 'ture'}))
    _one_line(err, f'{name}:=ture', 'true or false')


@pytest.mark.parametrize('value, words', [('abc', ('a number',)), ('1.5', ('[0, 1)',)),
                                          ('-0.1', ('[0, 1)',))])
def test_a_bad_damping_ratio_is_refused(value, words):
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(damping_ratio=value))
    _one_line(err, f'damping_ratio:={value}: expected', *words)


def test_defaults_start_three_nodes_on_the_file_as_it_is():
    plan = launch_plan(_arguments())
    assert list(plan.nodes) == ['plant_node', 'observer_node', 'monitor_node']
    assert plan.params_file == CONFIG and plan.notes == ()
    assert all(o['use_sim_time'] is False for o in plan.nodes.values())
    assert plan.nodes['plant_node'] == {'use_sim_time': False, 'plant.publish_clock': False}
    assert 'observer.publish' not in plan.nodes['observer_node']
    sim = launch_plan(_arguments(use_sim_time='true'))
    assert sim.nodes['plant_node']['plant.publish_clock'] is True
    assert launch_plan(_arguments(use_sim_time='true', publish_clock='false')).nodes[
        'plant_node']['plant.publish_clock'] is False


def _controller_view(plan):
    """Return the controller's settings as the launch gives them: file, then overrides."""
    values = load_parameter_file(plan.params_file, 'controller_node')
    values.update({k: v for k, v in plan.nodes['controller_node'].items()
                   if k != 'use_sim_time'})
    return Settings(values, node='controller')


def test_controller_true_gives_the_loop_what_it_needs_with_the_shipped_file():
    # the file's plant is the paper's lossless beam
    assert load_parameter_file(CONFIG, 'plant_node')['plant.damping_ratio'] == 0.0
    plan = launch_plan(_arguments(controller='true'))
    assert list(plan.nodes) == ['plant_node', 'observer_node', 'monitor_node',
                                'controller_node']
    for name in ('observer_node', 'controller_node'):
        assert plan.nodes[name]['observer.publish'] == 'sample'
    # one damping for the plant and the model (observer, and the controller's design
    # and check: the controller knows the model, not the plant)
    assert plan.nodes['plant_node']['plant.damping_ratio'] == CONTROLLER_DAMPING
    for name in ('observer_node', 'controller_node'):
        assert plan.nodes[name]['beam.damping_ratio'] == CONTROLLER_DAMPING
    assert 'beam.damping_ratio' not in plan.nodes['plant_node']
    sim_note, note = plan.notes
    assert 'beam.damping_ratio 0.002' in note and 'plant.damping_ratio 0.002' in note
    assert 'damping_ratio:=' in note
    # a simulated loop runs on the plant's /clock unless use_sim_time is given (on the
    # wall clock a plant behind it makes every estimate stale to the controller)
    assert all(o['use_sim_time'] is True for o in plan.nodes.values())
    assert plan.nodes['plant_node']['plant.publish_clock'] is True
    assert 'use_sim_time true' in sim_note and 'use_sim_time:=false' in sim_note
    wall = launch_plan(_arguments(controller='true', use_sim_time='false'))
    assert all(o['use_sim_time'] is False for o in wall.nodes.values())
    assert wall.nodes['plant_node']['plant.publish_clock'] is False
    assert not any('use_sim_time' in n for n in wall.notes)
    bag = launch_plan(_arguments(controller='true', publish_clock='false'))
    assert bag.nodes['observer_node']['use_sim_time'] is True
    assert bag.nodes['plant_node']['plant.publish_clock'] is False
    # the line says where /clock must come from (review: it said the plant drives it)
    (said,) = [n for n in bag.notes if 'use_sim_time' in n]
    assert 'publish_clock:=false' in said and 'plant_node drives' not in said, said
    st = _controller_view(plan)          # the controller's own validation passes
    assert st['observer.publish'] == 'sample' and st['beam.damping_ratio'] == 0.002


def test_damping_ratio_argument_is_shared_and_a_damped_file_is_kept(tmp_path):
    plan = launch_plan(_arguments(controller='true', damping_ratio='0.005',
                                  use_sim_time='true'))
    assert plan.notes == ()
    assert plan.nodes['plant_node']['plant.damping_ratio'] == 0.005
    assert plan.nodes['controller_node']['beam.damping_ratio'] == 0.005
    assert plan.nodes['observer_node']['beam.damping_ratio'] == 0.005
    # without the controller the argument is the plant's damping alone
    alone = launch_plan(_arguments(damping_ratio='0.01'))
    assert alone.nodes['plant_node']['plant.damping_ratio'] == 0.01
    assert 'controller_node' not in alone.nodes
    damped = tmp_path / 'damped.yaml'
    damped.write_text(open(CONFIG).read().replace('damping_ratio: 0.0 ', 'damping_ratio: 0.004 ')
                      .replace('damping_ratio: 0.002', 'damping_ratio: 0.004'))
    assert load_parameter_file(str(damped), 'plant_node')['plant.damping_ratio'] == 0.004
    assert load_parameter_file(str(damped), 'controller_node')['beam.damping_ratio'] == 0.004
    plan = launch_plan(_arguments(params_file=str(damped), controller='true',
                                  use_sim_time='false'))
    assert plan.nodes['plant_node']['plant.damping_ratio'] == 0.004
    assert plan.nodes['controller_node']['beam.damping_ratio'] == 0.004 and plan.notes == ()
    # the model's damping edited in /** only (what identify writes): the observer's wins
    # over config/beam.yaml's controller block, for both (review)
    model = tmp_path / 'model.yaml'
    model.write_text(open(CONFIG).read().replace(
        'damping_ratio: 0.0         # zeta of the model', 'damping_ratio: 0.004         # zeta'))
    plan = launch_plan(_arguments(params_file=str(model), controller='true'))
    for name in ('observer_node', 'controller_node'):
        assert plan.nodes[name]['beam.damping_ratio'] == 0.004, name
    assert plan.nodes['plant_node']['plant.damping_ratio'] == 0.004
    # a file whose plant alone is damped: the model takes the plant's damping, said
    plant_only = tmp_path / 'plant_only.yaml'
    text = open(CONFIG).read()
    plant_only.write_text(text.replace('damping_ratio: 0.002', 'damping_ratio: 0.0')
                          .replace('damping_ratio: 0.0         # zeta: modal',
                                   'damping_ratio: 0.006         # zeta: modal'))
    plan = launch_plan(_arguments(params_file=str(plant_only), controller='true',
                                  use_sim_time='false'))
    assert plan.nodes['plant_node']['plant.damping_ratio'] == 0.006
    assert plan.nodes['controller_node']['beam.damping_ratio'] == 0.006
    (note,) = plan.notes
    assert 'beam.damping_ratio 0.006' in note


def test_the_controller_exit_note():
    assert controller_exit_note(0) is None
    note = controller_exit_note(2)
    assert 'status 2' in note and 'OPEN' in note and '\n' not in note


@pytest.mark.parametrize('controller', ['false', 'true'])
def test_composed_gives_each_node_what_it_gets_alone(tmp_path, controller):
    """
    ``composed:=true``: the file, then one block per node: each node's view as when alone.

    The overrides differ per node (``plant.publish_clock`` for the plant only,
    ``observer.publish`` for the observer and the controller): one launch ``parameters``
    dict for the one process would give every node all of them.
    """
    alone = launch_plan(_arguments(controller=controller, use_sim_time='true'))
    plan = launch_plan(_arguments(controller=controller, use_sim_time='true',
                                  composed='true'))
    assert plan.composed and not alone.composed and plan.nodes == alone.nodes
    path = write_composed_parameters(plan, str(tmp_path))
    for name, overrides in alone.nodes.items():
        separate = {**load_parameter_file(CONFIG, name), **overrides}
        composed = {**load_parameter_file(CONFIG, name), **load_parameter_file(path, name)}
        assert composed == separate, name
    others = load_parameter_file(path, 'observer_node')
    assert 'plant.publish_clock' not in others
    assert ('observer.publish' in others) == (controller == 'true')


def test_the_composed_exit_note():
    assert composed_exit_note(0) is None
    note = composed_exit_note(2)
    assert 'status 2' in note and 'composed_node' in note and '\n' not in note


def test_an_overlay_file_comes_after_params_file_and_its_values_win(tmp_path):
    """``overlay_file:=calibrated.yaml``: every node takes it after params_file (21.2)."""
    assert launch_plan(_arguments()).files == (CONFIG,)
    overlay = tmp_path / 'calibrated.yaml'
    overlay.write_text('/**:\n  ros__parameters:\n    beam:\n      damping_ratio: 0.004\n'
                       '/**/controller_node:\n  ros__parameters:\n    beam:\n'
                       '      damping_ratio: 0.004\n')
    plan = launch_plan(_arguments(overlay_file=str(overlay), controller='true',
                                  use_sim_time='true'))
    assert plan.files == (CONFIG, str(overlay)) and plan.overlay_file == str(overlay)
    # the plan reads the file's values through the overlay: the identified model damping
    # is kept, and the lossless plant of the file gets it
    assert plan.nodes['controller_node']['beam.damping_ratio'] == 0.004
    assert plan.nodes['plant_node']['plant.damping_ratio'] == 0.004


@pytest.mark.parametrize('content, words', [
    (None, ('overlay_file:=', 'missing.yaml', 'No such file')),
    ('just a string\n', ('overlay_file:=', 'a mapping of node names')),
])
def test_a_bad_overlay_file_stops_the_launch_with_its_own_name(tmp_path, content, words):
    path = tmp_path / 'missing.yaml'
    if content is not None:
        path.write_text(content)
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(overlay_file=str(path)))
    text = _one_line(err, *words)
    assert 'params_file:=' not in text


def test_the_monitor_runs_niced_by_default_and_monitor_nice_sets_it():
    """``monitor_nice`` (default 10): the monitor's prefix; 0, or one composed process: none."""
    assert launch_plan(_arguments()).prefixes == {'monitor_node': 'nice -n 10'}
    assert launch_plan(_arguments(controller='true')).prefixes == {'monitor_node': 'nice -n 10'}
    assert launch_plan(_arguments(monitor_nice='19')).prefixes == {'monitor_node': 'nice -n 19'}
    assert launch_plan(_arguments(monitor_nice=' 0 ')).prefixes == {}
    # one process, one niceness: the loop's
    assert launch_plan(_arguments(composed='true')).prefixes == {}


@pytest.mark.parametrize('value', ['-1', '20', '1.5', 'ten', '', '10; rm -rf /', 'x' * 500])
def test_a_bad_monitor_nice_is_refused_in_one_line(value):
    with pytest.raises(LaunchArgumentError) as err:
        launch_plan(_arguments(monitor_nice=value))
    text = _one_line(err, 'monitor_nice:=', 'an integer 0 .. 19')
    assert len(text) < 200


def test_the_monitor_prefix_comes_before_a_launch_prefix_where_launch_applies_it():
    """``ros2 launch --launch-prefix P [--launch-prefix-filter R]``: nice first, then P."""
    plan = launch_plan(_arguments())
    assert node_prefix(plan, 'observer_node') is None           # launch's own rule
    assert node_prefix(plan, 'observer_node', 'gdb --args') is None
    assert node_prefix(plan, 'monitor_node') == 'nice -n 10'
    assert node_prefix(plan, 'monitor_node', 'gdb --args') == 'nice -n 10 gdb --args'
    assert node_prefix(plan, 'monitor_node', 'gdb --args', 'monitor.*') == (
        'nice -n 10 gdb --args')
    assert node_prefix(plan, 'monitor_node', 'gdb --args', 'observer_node') == 'nice -n 10'
    assert node_prefix(launch_plan(_arguments(monitor_nice='0')), 'monitor_node',
                       'gdb --args') is None


def test_the_monitor_prefix_runs_a_command_at_that_niceness():
    """The prefix as launch runs it (shlex.split, then the command): the child's niceness."""
    import shlex
    import subprocess
    import sys
    prefix = node_prefix(launch_plan(_arguments(monitor_nice='7')), 'monitor_node')
    base = int(subprocess.run([sys.executable, '-c', 'import os; print(os.nice(0))'],
                              capture_output=True, text=True, check=True).stdout)
    out = subprocess.run(shlex.split(prefix) + [sys.executable, '-c',
                                                'import os; print(os.nice(0))'],
                         capture_output=True, text=True, check=True).stdout
    assert int(out) == min(base + 7, 19)
