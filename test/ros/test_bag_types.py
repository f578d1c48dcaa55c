"""Message type names a bag gives ``play`` (issue 19.1): nothing imported but installed ROS."""

import os
import subprocess
import sys

from beam_observer.recorded import codec
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))


def write_mcap(path, schema_name):
    """Write a bare ``.mcap`` of one JointState message whose schema is named `schema_name`."""
    from mcap.writer import Writer
    msgdef, _ = codec.typestore().generate_msgdef(codec.JOINT_STATE, ros_version=2)
    with open(path, 'wb') as fh:
        writer = Writer(fh)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema(schema_name, 'ros2msg', msgdef.encode())
        channel = writer.register_channel('/beam/outputs', 'cdr', schema)
        writer.add_message(channel, 10**9, codec.encode_joint_state(10**9, ['y0'],
                                                                    position=[1.0]), 10**9)
        writer.finish()
    return path


@pytest.mark.parametrize('name', ['evil/msg/JointState', 'this/msg/JointState', 'a/b', '',
                                  '.x/msg/X', 'a/b/c/d', 'evil/msg/Joint\x00State',
                                  'evil/msg/X\n\x1b[31mFAKE'])
def test_play_of_a_bag_naming_a_strange_type_imports_nothing(name, tmp_path):
    """An ``evil.py`` in the working directory is not run; each name: one line, exit 2."""
    marker = tmp_path / 'ran'
    (tmp_path / 'evil.py').write_text(f'open({str(marker)!r}, "w").close()\n')
    (tmp_path / 'this.py').write_text(f'open({str(marker)!r}, "w").close()\n')
    bag = write_mcap(str(tmp_path / 'b.mcap'), name)
    env = dict(os.environ, PYTHONPATH=ROOT)
    run = subprocess.run([sys.executable, '-m', 'beam_observer', 'play', bag, '--delay', '0'],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    assert run.stderr.count('\n') == 1 and run.stderr.rstrip('\n').isprintable(), run.stderr
    assert 'Traceback' not in run.stderr
    assert not marker.exists()


def test_message_class_refuses_a_shadowing_module_in_the_working_directory(tmp_path):
    """A ``diagnostic_msgs`` package in cwd ahead of the installed one is refused, not run."""
    code = ('import sys; sys.path.insert(0, "")\n'
            'from beam_observer.recorded.errors import BagError\n'
            'from beam_observer.ros.record_play import message_class\n'
            'assert message_class("sensor_msgs/msg/JointState").__name__ == "JointState"\n'
            'try:\n'
            '    message_class("diagnostic_msgs/msg/DiagnosticStatus")\n'
            'except BagError as err:\n'
            '    print("refused:", err)\n')
    pkg = tmp_path / 'diagnostic_msgs'
    pkg.mkdir()
    (pkg / '__init__.py').write_text(f'open({str(tmp_path / "ran")!r}, "w").close()\n')
    run = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env=dict(os.environ, PYTHONPATH=ROOT))
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith('refused: message type diagnostic_msgs/msg/DiagnosticStatus'
                                 ': diagnostic_msgs would be imported from'), run.stdout
    assert not (tmp_path / 'ran').exists()


def write_topic_mcap(path, topic):
    """Write a bare ``.mcap`` of one JointState message on `topic`."""
    from mcap.writer import Writer
    msgdef, _ = codec.typestore().generate_msgdef(codec.JOINT_STATE, ros_version=2)
    with open(path, 'wb') as fh:
        writer = Writer(fh)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema(codec.JOINT_STATE, 'ros2msg', msgdef.encode())
        channel = writer.register_channel(topic, 'cdr', schema)
        writer.add_message(channel, 10**9, codec.encode_joint_state(10**9, ['y0'],
                                                                    position=[1.0]), 10**9)
        writer.finish()
    return path


BAD_TOPICS = ['/x y', '/beam/commands\x00junk', '/' + 'a' * 5000, '/x\n\x1b[31mFAKE', '/x//y']


@pytest.mark.parametrize('topic', BAD_TOPICS)
def test_play_of_a_bag_with_an_invalid_topic_name_is_one_line(topic, tmp_path):
    """Check the name before rclpy: a traceback before, a NUL published on /beam/commands."""
    from beam_observer.recorded.errors import BagError
    from beam_observer.ros.record_play import play
    bag = write_topic_mcap(str(tmp_path / 'b.mcap'), topic)
    with pytest.raises(BagError, match='not a valid ROS topic name') as err:
        play(bag, start_wait=0)
    text = str(err.value)
    assert text.isprintable() and len(text) < 400, text


@pytest.mark.parametrize('how', ['namespace', 'topic'])
def test_record_with_an_invalid_topic_name_is_one_line_and_creates_nothing(how, tmp_path,
                                                                           capsys):
    """``record --namespace 'a b'`` died in a ValueError traceback (exit 1)."""
    from beam_observer.cli import main
    bag = tmp_path / 'r1'
    args = (['--namespace', 'a b'] if how == 'namespace' else
            ['--topics', '/x y:std_msgs/msg/Float64'])
    assert main(['record', str(bag), '--duration', '0.1', *args]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'not a valid ROS topic name' in err, err
    assert not bag.exists()
