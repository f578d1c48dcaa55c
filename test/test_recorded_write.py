"""Writing recorded data without ROS: `beam_observer.recorded.writer` (docs/recorded.md)."""

import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))
NS = 10**9


def replay_result(n_samples=50, modes=3, outputs=2, truth=True):
    """Return a small replay result: what `write_bag` and `write_csv` take."""
    rng = np.random.default_rng(7)
    stamps = [NS + k * 1_000_000 for k in range(n_samples)]
    return SimpleNamespace(
        stamps=stamps, mode_names=[f'mode{i}' for i in range(modes)],
        output_names=[f'y{i}' for i in range(outputs)],
        states=list(rng.standard_normal((n_samples, 2 * modes))),
        last_innovations=list(rng.standard_normal((n_samples, outputs))),
        measures=[tuple(rng.random(3)) if truth else None for _ in range(n_samples)])


def read_back(path):
    """Decode every message of the bag at `path` with the mcap library (independent)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    files = [f for f in os.listdir(path) if f.endswith('.mcap')]
    assert len(files) == 1, files
    out = {}
    with open(os.path.join(path, files[0]), 'rb') as fh:
        for _, channel, message, ros_msg in make_reader(
                fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, ros_msg))
    return out


def test_write_bag_runs_without_ros_and_reads_back(tmp_path):
    """The replay's bag is written by the ROS-free layer; rclpy stays out of the process."""
    out = tmp_path / 'res'
    code = (
        'import sys, pickle\n'
        'from beam_observer.recorded.writer import write_bag\n'
        f'res = pickle.load(open({str(tmp_path / "res.pkl")!r}, "rb"))\n'
        f'write_bag({str(out)!r}, res, method="sampled")\n'
        'bad = sorted(m for m in sys.modules if m.split(".")[0] in '
        '("rclpy", "rosidl_runtime_py", "sensor_msgs", "std_msgs"))\n'
        'print(bad)\n')
    import pickle
    res = replay_result()
    with open(tmp_path / 'res.pkl', 'wb') as fh:
        pickle.dump(res, fh)
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == '[]', run.stdout
    got = read_back(out)
    est = got['/beam/estimate']
    assert [t for t, _ in est] == res.stamps
    for (_, msg), state in zip(est, res.states):
        assert list(msg.position) == list(state[:3]) and list(msg.velocity) == list(state[3:])
    assert [m.data for _, m in got['/beam/error_norm_sq']] == [m[0] for m in res.measures]
    assert (out / 'metadata.yaml').is_file()


def test_record_play_is_the_only_recorded_data_module_that_uses_rclpy():
    """``ros/bag.py`` is gone; of the recorded-data modules only record_play uses ROS."""
    import ast
    assert not os.path.exists(os.path.join(ROOT, 'beam_observer', 'ros', 'bag.py'))
    users = []
    names = [os.path.join('recorded', n) for n in
             sorted(os.listdir(os.path.join(ROOT, 'beam_observer', 'recorded')))
             if n.endswith('.py')] + [os.path.join('ros', 'record_play.py')]
    for name in names:
        src = open(os.path.join(ROOT, 'beam_observer', name)).read()
        imported = set()
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.ImportFrom):
                imported.add((node.module or '').split('.')[0])
            elif isinstance(node, ast.Import):
                imported.update(a.name.split('.')[0] for a in node.names)
        if 'rclpy' in imported:
            users.append(name)
    assert len(names) > 5 and users == [os.path.join('ros', 'record_play.py')]


# -- message type names (issue 19.1) ---------------------------------------------------
BAD_NAMES = ['a/b', '', '.x/msg/X', 'a/b/c/d', 'sensor_msgs/msg/Joint\x00State',
             'sensor_msgs/msg/JointState\n', '../evil/msg/X', 'evil.sub/msg/X',
             'sensor_msgs/srv/JointState', 'Sensor_msgs/msg/JointState', 'os/msg/system ']


def assert_one_line(text):
    assert text and '\n' not in text.rstrip('\n') and text.rstrip('\n').isprintable(), text


@pytest.mark.parametrize('name', BAD_NAMES)
def test_a_type_name_not_package_msg_name_is_refused_in_one_line(name):
    from beam_observer.recorded.errors import BagError
    from beam_observer.recorded.msgtypes import check_msgtype
    with pytest.raises(BagError) as err:
        check_msgtype(name)
    assert_one_line(str(err.value))


def test_only_installed_interfaces_are_accepted(tmp_path):
    from beam_observer.recorded.errors import BagError
    from beam_observer.recorded.msgtypes import installed_interface, interface_packages
    # an ament index of one prefix: one package with one message
    index = tmp_path / 'share' / 'ament_index' / 'resource_index' / 'rosidl_interfaces'
    index.mkdir(parents=True)
    (index / 'beam_msgs').write_text('msg/Beam.idl\nmsg/Beam.msg\nsrv/Do.srv\n')
    found = interface_packages([str(tmp_path)])
    assert found == {'beam_msgs': (str(tmp_path), {'Beam'})}
    assert installed_interface('beam_msgs/msg/Beam', found)[:2] == ('beam_msgs', 'Beam')
    for name in ('beam_msgs/msg/Do', 'sensor_msgs/msg/JointState', 'this/msg/JointState',
                 'evil/msg/JointState'):
        with pytest.raises(BagError) as err:
            installed_interface(name, found)
        assert_one_line(str(err.value))
    # no index at all: the common_interfaces packages only
    assert installed_interface('sensor_msgs/msg/JointState', {})[:2] == ('sensor_msgs',
                                                                         'JointState')
    with pytest.raises(BagError):
        installed_interface('evil/msg/JointState', {})


@pytest.mark.parametrize('item', ['x:a/b', 'x:evil/msg/JointState', 'x:this/msg/JointState',
                                  'x:.x/msg/X', 'x:a/b/c/d', 'x:std_msgs/msg/Flo\x00at64',
                                  'x:\x1b[2Jstd_msgs/msg/Float64'])
def test_record_refuses_a_bad_topic_type_in_one_line_before_anything(
        item, tmp_path, capsys, monkeypatch):
    from beam_observer.cli import main
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'evil.py').write_text(f'open({str(tmp_path / "ran")!r}, "w").close()\n')
    assert main(['record', str(tmp_path / 'out'), '--topics', item]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1, err
    assert_one_line(err)
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'ran').exists()
