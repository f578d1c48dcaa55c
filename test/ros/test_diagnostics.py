"""Echoes of message content are cut at the source and in every status."""

from beam_observer.ros import diagnostics
from beam_observer.ros.messages import cut, describe_names, MAX_ECHO, read_vector, SampleError
from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState


def test_cut_keeps_short_text_and_says_how_long_long_text_was():
    assert cut('short') == 'short'
    assert cut('x' * MAX_ECHO) == 'x' * MAX_ECHO
    long = cut('y' * 1_000_000)
    assert len(long) == MAX_ECHO and long.endswith('yyy...(1000000 chars)')
    assert len(cut('z' * 500, 60)) == 60
    assert cut(12345) == '12345'


def test_describe_names_cuts_each_name_and_the_list():
    text = describe_names(['m' * 1_000_000] * 8)
    assert len(text) <= MAX_ECHO
    assert text.startswith("8 names ['mmm") and text.count('...(1000000 chars)') == 4
    assert describe_names(('a', 'b')) == "['a', 'b']"
    assert describe_names([]) == '[]'
    assert len(describe_names(['n'] * 10 ** 6)) <= MAX_ECHO


def test_wrong_names_with_eight_1_mb_names_give_a_short_error():
    msg = JointState(name=['q' * 1_000_000] * 8, position=[0.0] * 8)
    with pytest.raises(SampleError) as err:
        read_vector(msg, 'position', ['a', 'b'])
    assert err.value.reason == 'wrong_names'
    assert len(str(err.value)) <= MAX_ECHO + 40, len(str(err.value))
    assert "expected ['a', 'b'], got 8 names ['qqqq" in str(err.value), str(err.value)
    assert not str(err.value).endswith('chars)')        # the detail itself was not cut


def test_sample_error_cuts_any_detail():
    err = SampleError('r' * 1000, 'd' * 10 ** 6)
    assert len(err.reason) == 40 and len(err.detail) == MAX_ECHO
    assert len(str(err)) == 40 + 2 + MAX_ECHO


def test_status_cuts_message_keys_values_and_the_number_of_values():
    values = {f'key_{k}' * 1000: 'v' * 10 ** 6 for k in range(1000)}
    status = diagnostics.status('/n' * 10 ** 5, 'c', diagnostics.STALE, 'm' * 8_000_000, values)
    assert status.level == b'\x03'
    assert len(status.message) == diagnostics.MAX_MESSAGE
    assert len(status.name) == diagnostics.MAX_MESSAGE
    assert len(status.values) == diagnostics.MAX_VALUES
    assert all(len(kv.key) <= diagnostics.MAX_VALUE and len(kv.value) <= diagnostics.MAX_VALUE
               for kv in status.values)
    last = status.values[-1]
    assert last.key == 'values_left_out' and last.value == str(1000 - diagnostics.MAX_VALUES + 1)
    size = len(serialize_message(diagnostics.array(_stamp(), [status])))
    assert size < 40_000, size


def test_status_keeps_small_values_unchanged():
    status = diagnostics.status('/beam/monitor_node', 'error', diagnostics.OK, 'fine',
                                {'matches': 3, 'error_norm_sq': 1.5e-20})
    assert status.name == '/beam/monitor_node: error' and status.message == 'fine'
    assert [(kv.key, kv.value) for kv in status.values] == [('matches', '3'),
                                                            ('error_norm_sq', '1.5e-20')]


def _stamp():
    return DiagnosticArray().header.stamp
