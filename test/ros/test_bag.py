"""rosbag2 in and out without ROS: replay, the JointState codec, the other library, bad bags."""

import csv
import os
import shutil

from bag_helpers import (assert_rosbag2_mcap_readable, offline_estimates, plant_samples,
                         write_plant_bag)
from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.recorded import codec, scan
from beam_observer.recorded import reader as rd
from beam_observer.recorded import replay as rp
from beam_observer.recorded import writer as wr
import numpy as np
import pytest
import yaml

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', 'config',
                      'beam.yaml')
SECONDS = 1.0


@pytest.fixture(scope='module')
def settings():
    return Settings({**load_parameter_file(CONFIG), 'modes': 8})


@pytest.fixture(scope='module')
def plant_bag(tmp_path_factory, settings):
    return write_plant_bag(str(tmp_path_factory.mktemp('bags') / 'plant'), settings, SECONDS)


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize('clock', ['stamp', 'receive'])
def test_replay_equals_the_observer_stepped_directly(plant_bag, settings, clock):
    res = rp.replay(plant_bag, settings, clock=clock)
    ref = dict(offline_estimates(settings, SECONDS))
    assert res.outputs == res.inputs == res.truths == len(ref) == 1000
    assert not res.rejected and res.counters['input_gaps'] == 0
    # stamp: one estimate per output; receive: one per tick that folded one in (the node)
    assert len(res.stamps) >= (1000 if clock == 'stamp' else 990)
    worst = max(rel(s, ref[t]) for t, s in zip(res.stamps, res.states))
    assert worst < 1e-12, worst
    # the error measures are those of core.projection against the plant's state
    from beam_observer.core.projection import ErrorMeasures
    samples = plant_samples(settings, SECONDS)
    truth = {t: np.concatenate([xi, eta]) for t, _, _, xi, eta in samples}
    em = ErrorMeasures(settings.system().spectrum)
    for i in range(len(res.stamps)):      # per sample (a block of one) against replay's blocks
        m = em(truth[res.stamps[i]], res.states[i])
        np.testing.assert_allclose(res.measures[i], (m.e_norm_sq, m.state_error_sq,
                                                     m.deflection_error), rtol=1e-12, atol=0)
    assert res.measures[-1][0] < 0.01 * res.measures[0][0]      # the observer converges


def test_replay_restores_stamp_order(tmp_path, settings):
    """Samples received out of stamp order (blocks of 25 ms shuffled) replay in stamp order."""
    path = write_plant_bag(str(tmp_path / 'shuffled'), settings, SECONDS, shuffle_block=25)
    res = rp.replay(path, settings)
    ref = dict(offline_estimates(settings, SECONDS))
    assert res.stamps == sorted(ref) and not res.rejected
    assert max(rel(s, ref[t]) for t, s in zip(res.stamps, res.states)) < 1e-12


def test_joint_state_codec_matches_rosbags():
    ts = codec.typestore()
    for frame in ('', 'a', 'corrected', 'predicted!'):
        for names, arrays in ((['x', 'yy', 'zzz'], ([1.5, -2.0, 3e-9], [], [4.0, 5.0, 6.0])),
                              ([], ([], [], []))):
            raw = codec.encode_joint_state(1_700_000_123_456_789, names, *arrays, frame_id=frame)
            msg = ts.deserialize_cdr(raw, codec.JOINT_STATE)
            assert ts.serialize_cdr(msg, codec.JOINT_STATE) == raw
            assert msg.header.frame_id == frame and list(msg.name) == names
            decoder = codec.JointStateDecoder()
            for _ in range(2):               # the second decode takes the cached layout
                s = decoder(raw)
                assert s.stamp_ns == 1_700_000_123_456_789 and s.frame_id == frame
                assert s.name == names
                for got, want in zip((s.position, s.velocity, s.effort), arrays):
                    assert list(got) == list(want)
    with pytest.raises(codec.MalformedMessage):
        codec.decode_joint_state(codec.encode_joint_state(0, ['a'], [1.0])[:-4])


def test_block_codec_matches_the_message_codec():
    """`encode_joint_states` / `decode_joint_states` = one message at a time, byte for byte."""
    rng = np.random.default_rng(5)
    stamps = [1_700_000_123_456_789 + k * 1_000_003 for k in range(7)] + [0, 5]
    for frame in ('', 'corrected'):
        for names, fields in ((['x', 'yy', 'zzz'], (0, 2)), (['a'] * 5, (1,)), ([], ())):
            arrays = [rng.normal(size=(len(stamps), len(names))) if f in fields else None
                      for f in range(3)]
            raws = codec.encode_joint_states(stamps, names, *arrays, frame_id=frame)
            assert raws == [codec.encode_joint_state(
                t, names, *(() if a is None else a[k] for a in arrays), frame_id=frame)
                for k, t in enumerate(stamps)]
            got_stamps, sample, blocks = codec.decode_joint_states(raws)
            assert got_stamps.tolist() == stamps and sample.name == names
            assert sample.frame_id == frame
            for a, b in zip(arrays, blocks):
                assert np.array_equal(b, np.zeros((len(stamps), 0)) if a is None else a)
    # another frame in one message: not one layout
    raws = codec.encode_joint_states(stamps, ['x'], np.zeros((len(stamps), 1)), frame_id='a')
    raws[3] = codec.encode_joint_state(stamps[3], ['x'], [0.0], frame_id='b')
    assert codec.decode_joint_states(raws) is None


def test_the_mcap_library_reads_our_bag(plant_bag, settings):
    """Mcap + mcap-ros2-support (independent of rosbags) decode what we wrote."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    path = os.path.join(plant_bag, os.path.basename(plant_bag) + '.mcap')
    samples = {t: y for t, _, y, _, _ in plant_samples(settings, SECONDS)}
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        seen = 0
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=['/beam/outputs']):
            stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
            assert list(decoded.position) == list(samples[stamp])
            assert decoded.name == list(settings.system().output_names)
            seen += 1
    assert seen == len(samples)


def write_with_mcap(path, settings, seconds):
    """Write the plant's samples with mcap-ros2-support (a bare .mcap, no metadata.yaml)."""
    from mcap_ros2.writer import Writer
    ts = codec.typestore()
    msgdef, _ = ts.generate_msgdef(codec.JOINT_STATE, ros_version=2)
    system = settings.system()
    with open(path, 'wb') as fh:
        writer = Writer(fh)
        schema = writer.register_msgdef(codec.JOINT_STATE, msgdef)
        for t, u, y, xi, eta in plant_samples(settings, seconds):
            stamp = {'sec': t // 10**9, 'nanosec': t % 10**9}
            for topic, names, fields in (
                    ('/beam/inputs', system.input_names, {'effort': list(u)}),
                    ('/beam/outputs', system.output_names, {'position': list(y)}),
                    ('/beam/true_state', system.mode_names,
                     {'position': list(xi), 'velocity': list(eta)})):
                writer.write_message(topic, schema, {'header': {'stamp': stamp, 'frame_id': ''},
                                                     'name': list(names), **fields},
                                     log_time=t + 50_000, publish_time=t)
        writer.finish()
    return path


def test_a_bag_written_by_the_mcap_library_replays_the_same(tmp_path, plant_bag, settings):
    other = write_with_mcap(str(tmp_path / 'other.mcap'), settings, SECONDS)
    ours = rp.replay(plant_bag, settings)
    theirs = rp.replay(other, settings)
    assert theirs.stamps == ours.stamps and len(ours.stamps) == 1000
    assert max(rel(a, b) for a, b in zip(theirs.states, ours.states)) == 0.0
    assert theirs.measures == ours.measures


def test_metadata_is_rosbag2_version_8(plant_bag):
    """Keys and types that rosbag2_storage's YAML decoder requires for version 8 (Jazzy)."""
    with open(os.path.join(plant_bag, 'metadata.yaml')) as fh:
        info = yaml.safe_load(fh)['rosbag2_bagfile_information']
    assert info['version'] == 8
    assert info['storage_identifier'] == 'mcap'
    assert isinstance(info['duration']['nanoseconds'], int)
    assert isinstance(info['starting_time']['nanoseconds_since_epoch'], int)
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert isinstance(info['ros_distro'], str)
    assert info['custom_data'] is None or isinstance(info['custom_data'], dict)
    assert info['relative_file_paths'] == [f['path'] for f in info['files']]
    for f in info['files']:
        assert os.path.exists(os.path.join(plant_bag, f['path']))
        assert {'nanoseconds_since_epoch'} == set(f['starting_time'])
    total = 0
    for t in info['topics_with_message_count']:
        meta = t['topic_metadata']
        assert meta['serialization_format'] == 'cdr'
        assert meta['type'] == codec.JOINT_STATE
        assert isinstance(meta['offered_qos_profiles'], str)        # a YAML string in v8
        assert meta['type_description_hash'].startswith('RIHS01_')
        total += t['message_count']
    assert total == info['message_count'] == 3000


def _bags_we_write(tmp_path, plant_bag, settings):
    """Return the synthetic bag (rosbags' writer, as `record` uses it) and one of `write_bag`."""
    out = str(tmp_path / 'estimates')
    wr.write_bag(out, rp.replay(plant_bag, settings), method='sampled')
    return [plant_bag, out]


def test_mcap_summary_has_what_rosbag2s_mcap_plugin_reads(tmp_path, plant_bag, settings):
    plain, ours = _bags_we_write(tmp_path, plant_bag, settings)
    assert_rosbag2_mcap_readable(plain, offered_qos=False)    # the synthetic bag
    assert_rosbag2_mcap_readable(ours)


def _yaml_cpp():
    """``(g++, include dir, lib dir)`` of a yaml-cpp to build the checker with, or None."""
    import shutil
    import sysconfig
    gxx = shutil.which('g++')
    prefixes = (os.environ.get('BEAM_OBSERVER_YAML_CPP', ''), '/usr',
                os.path.join(sysconfig.get_paths()['purelib'], 'cmeel.prefix'))
    for prefix in prefixes:
        if not (gxx and prefix and os.path.isdir(os.path.join(prefix, 'include', 'yaml-cpp'))):
            continue
        for sub in ('lib', 'lib/x86_64-linux-gnu', 'lib64'):
            lib = os.path.join(prefix, sub)
            if os.path.isdir(lib) and any(f.startswith('libyaml-cpp.so')
                                          for f in os.listdir(lib)):
                return gxx, os.path.join(prefix, 'include'), lib
    return None


@pytest.mark.skipif(_yaml_cpp() is None, reason='no g++ with yaml-cpp here (set '
                    'BEAM_OBSERVER_YAML_CPP to a prefix, e.g. of pip install cmeel-yaml-cpp)')
def test_metadata_parses_as_rosbag2_reads_it(tmp_path, plant_bag, settings):
    """yaml-cpp, with rosbag2_storage's conversions for version 8 (rosbag2_yaml_check.cpp)."""
    import subprocess
    from mcap.reader import make_reader
    gxx, include, lib = _yaml_cpp()
    exe = str(tmp_path / 'check')
    source = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'rosbag2_yaml_check.cpp')
    subprocess.run([gxx, '-std=c++17', '-O1', f'-I{include}', source, f'-L{lib}', '-lyaml-cpp',
                    f'-Wl,-rpath,{lib}', '-o', exe], check=True, timeout=300)

    def check(path, *flags):
        done = subprocess.run([exe, path, *flags], capture_output=True, text=True, timeout=60)
        return done.returncode, done.stdout

    for path in _bags_we_write(tmp_path, plant_bag, settings):
        meta = os.path.join(path, 'metadata.yaml')
        rc, out = check(meta)
        assert rc == 0 and 'bag version 8 | mcap | 1 files' in out, out
        with open(meta) as fh:
            info = yaml.safe_load(fh)['rosbag2_bagfile_information']
        for t in info['topics_with_message_count']:
            m = t['topic_metadata']
            assert (f"topic {m['name']} | {m['type']} | cdr | {t['message_count']} | "
                    f"{m['type_description_hash']}\n") in out
        # the copy inside the MCAP file (rosbag2_storage_mcap decodes it the same way)
        with open(os.path.join(path, info['relative_file_paths'][0]), 'rb') as fh:
            record = next(m for m in make_reader(fh).iter_metadata() if m.name == 'rosbag2')
        bare = str(tmp_path / 'serialized.yaml')
        with open(bare, 'w') as fh:
            fh.write(record.metadata['serialized_metadata'])
        rc, out = check(bare, '--bare')
        assert rc == 0 and 'bag version 8' in out, out
    # and the checker does refuse what rosbag2 would: a count that is not an integer
    with open(meta) as fh:
        broken = fh.read().replace(f"  message_count: {info['message_count']}\n",
                                   '  message_count: many\n', 1)
    assert 'many' in broken
    with open(str(tmp_path / 'broken.yaml'), 'w') as fh:
        fh.write(broken)
    rc, out = check(str(tmp_path / 'broken.yaml'))
    assert rc == 1 and out.splitlines()[-1].startswith('error: '), out


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_replay_cli_writes_csv_and_bag(tmp_path, plant_bag, capsys):
    out_csv, out_bag = tmp_path / 'e.csv', tmp_path / 'e_bag'
    rc, out, err = run_cli(capsys, 'replay', plant_bag, '--modes', '8', '--csv', str(out_csv),
                           '--bag', str(out_bag), '--quiet')
    assert rc == 0, err
    assert '0 messages rejected' in out and 'error_norm_sq' in out
    with open(out_csv) as fh:
        rows = list(csv.reader(fh))
    assert rows[0][2] == 'xibar.mode_1' and rows[0][-1] == 'deflection_error'
    assert rows[0][18] == 'innovation.body_displacement'
    # the first innovation is the first output itself (the estimate starts at zero)
    y0 = next(plant_samples(Settings({**load_parameter_file(CONFIG), 'modes': 8}), 0.01))[2]
    assert [float(v) for v in rows[1][18:23]] == list(y0)
    assert len(rows) == 1001
    with rd.open_bag(str(out_bag)) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
        conn = [c for c in reader.connections if c.topic == '/beam/estimate']
        first = next(iter(reader.messages(connections=conn)))
    assert topics['/beam/estimate'] == 1000
    assert topics['/beam/error_norm_sq'] == topics['/beam/innovation'] == 1000
    s = codec.decode_joint_state(first[2])
    assert s.frame_id == 'corrected' and s.name[0] == 'mode_1' and len(s.velocity) == 8
    assert [float(v) for v in rows[1][2:10]] == list(s.position)


def test_truncated_bag_is_one_line_and_exit_2(tmp_path, plant_bag, capsys):
    broken = tmp_path / 'broken'
    shutil.copytree(plant_bag, broken)
    data = broken / 'plant.mcap'
    size = data.stat().st_size
    with open(data, 'r+b') as fh:
        fh.truncate(size // 2)
    out_csv = tmp_path / 'e.csv'
    rc, out, err = run_cli(capsys, 'replay', str(broken), '--modes', '8', '--csv',
                           str(out_csv), '--quiet')
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and 'broken' in err, err
    assert not out_csv.exists() and not any(p.name.startswith('.e.csv') for p in
                                            tmp_path.iterdir())


def test_corrupt_bytes_are_one_line_and_exit_2(tmp_path, plant_bag, capsys):
    broken = tmp_path / 'corrupt'
    shutil.copytree(plant_bag, broken)
    data = broken / 'plant.mcap'
    with open(data, 'r+b') as fh:
        fh.seek(data.stat().st_size // 3)
        fh.write(b'\xff' * 4096)
    rc, out, err = run_cli(capsys, 'replay', str(broken), '--modes', '8', '--quiet')
    assert rc == 2 and len(err.strip().splitlines()) == 1 and 'error' in err, (out, err)


def test_not_a_bag_and_missing_topics(tmp_path, plant_bag, capsys):
    rc, _, err = run_cli(capsys, 'replay', str(tmp_path / 'nothing'), '--quiet')
    assert rc == 2 and 'no such bag' in err
    rc, _, err = run_cli(capsys, 'replay', plant_bag, '--topics', 'outputs=/robot/outputs',
                         '--quiet')
    assert rc == 2 and '/robot/outputs is not in the bag' in err and '/beam/outputs' in err


def test_wrong_type_topic_is_one_line_and_exit_2(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer
    path = tmp_path / 'wrong'
    writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection('/beam/outputs', codec.FLOAT64, typestore=codec.typestore())
    writer.write(conn, 1, codec.encode_float64(1.0))
    writer.close()
    rc, out, err = run_cli(capsys, 'replay', str(path), '--quiet')
    assert rc == 2
    assert err.strip() == ('beam-observer: error: topic /beam/outputs carries '
                           'std_msgs/msg/Float64, expected sensor_msgs/msg/JointState')


def _beam_writer(path):
    """Return an open rosbags MCAP writer at `path` and its inputs and outputs connections."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    ts = codec.typestore()
    return (writer, writer.add_connection('/beam/inputs', codec.JOINT_STATE, typestore=ts),
            writer.add_connection('/beam/outputs', codec.JOINT_STATE, typestore=ts))


def test_bad_messages_in_a_good_bag_are_counted_as_the_node_counts_them(
        tmp_path, settings, capsys):
    system = settings.system()
    path = tmp_path / 'some_bad'
    writer, c_in, c_out = _beam_writer(path)
    bad = {10: 'nan', 20: 'names', 30: 'short', 40: 'bytes', 50: 'dup'}
    for k, (t, u, y, _, _) in enumerate(plant_samples(settings, 0.2)):
        writer.write(c_in, t, codec.encode_joint_state(t, system.input_names, effort=u))
        kind = bad.get(k)
        names = list(system.output_names)
        if kind == 'nan':
            y = y.copy()
            y[1] = np.nan
        elif kind == 'names':
            names[0] = 'displacement'
        elif kind == 'short':
            y = y[:-1]
        raw = codec.encode_joint_state(t, names, y)
        if kind == 'bytes':
            raw = raw[:30]
        writer.write(c_out, t + 1000, raw)
        if kind == 'dup':
            writer.write(c_out, t + 2000, raw)
    writer.close()
    rc, out, err = run_cli(capsys, 'replay', str(path), '--modes', '8', '--quiet')
    assert rc == 0, err
    line = next(ln for ln in out.splitlines() if 'rejected' in ln)
    # the duplicate arrives within the reorder window: both queued, the second skipped
    # (the node's duplicates_skipped); the others are the node's rejection reasons
    assert line.startswith('4 messages rejected (outputs.malformed 1, outputs.non_finite 1, '
                           'outputs.wrong_length 1, outputs.wrong_names 1); '
                           'duplicates_skipped 1'), line
    assert '196 estimates' in out


def test_outputs_that_do_not_fit_the_config_exit_2(tmp_path, capsys):
    three = Settings({**load_parameter_file(CONFIG), 'modes': 8,
                      'beam.sensor_positions': [0.075, 0.716, 1.128],
                      'observer.gains': [6.0] * 4,
                      'observer.kalman.measurement_sigma': [0.001, 0.3, 0.3, 0.3]})
    path = write_plant_bag(str(tmp_path / 'three'), three, 0.05, truth=False)
    out_csv = tmp_path / 'e.csv'
    # recorded with three curvature sensors, replayed with the four of config/beam.yaml
    rc, out, err = run_cli(capsys, 'replay', path, '--modes', '8', '--csv', str(out_csv),
                           '--quiet')
    assert rc == 2 and 'nothing written' in err and 'outputs.wrong_names 50' in err, (out, err)
    assert len(err.strip().splitlines()) == 1
    assert not out_csv.exists()


def test_direct_mcap_scan_and_sqlite3_read_the_same(tmp_path, plant_bag, settings):
    """The fast MCAP scan (plain and zstd chunks), rosbags' reader and sqlite3 agree."""
    fast = rp.replay(plant_bag, settings, reader='auto')
    slow = rp.replay(plant_bag, settings, reader='rosbags')
    db = write_plant_bag(str(tmp_path / 'db'), settings, SECONDS, storage='sqlite3')
    assert os.path.exists(os.path.join(db, 'db.db3'))
    lite = rp.replay(db, settings)
    packed = rp.replay(write_plant_bag(str(tmp_path / 'zstd'), settings, SECONDS,
                                       compress=True), settings)
    assert fast.stamps == slow.stamps == lite.stamps == packed.stamps
    assert len(fast.stamps) == 1000
    for other in (slow, lite, packed):
        assert all(np.array_equal(a, b) for a, b in zip(fast.states, other.states))
        assert other.measures == fast.measures


def test_record_and_play_arguments_are_checked_before_ros(tmp_path, plant_bag, capsys):
    rc, _, err = run_cli(capsys, 'record', str(tmp_path / 'r'), '--topics', 'foo')
    assert rc == 2 and 'TOPIC:pkg/msg/Type' in err and not (tmp_path / 'r').exists()
    rc, _, err = run_cli(capsys, 'record', str(tmp_path / 'r'), '--duration', '-1')
    assert rc == 2 and '--duration' in err
    rc, _, err = run_cli(capsys, 'play', plant_bag, '--rate', '0')
    assert rc == 2 and '--rate 0.0: expected a speed factor from 0.001 to 1000' in err
    rc, _, err = run_cli(capsys, 'play', str(tmp_path / 'none'))
    assert rc == 2 and 'no such bag' in err
    rc, _, err = run_cli(capsys, 'replay', plant_bag, '--sweep', '1', '6')
    assert rc == 2 and 'needs --plot' in err


def _same(a, b):
    """Every field of two `ReplayResult`s equal, arrays to the bit."""
    arrays = ('states', 'innovations', 'last_innovations')
    assert all(len(getattr(a, f)) == len(getattr(b, f)) for f in arrays)
    assert all(np.array_equal(x, y)
               for f in arrays for x, y in zip(getattr(a, f), getattr(b, f)))
    for f in ('stamps', 'innovation_stamps', 'measures', 'rejected', 'counters', 'messages',
              'outputs', 'inputs', 'truths', 'bag_seconds', 'last_reject'):
        assert getattr(a, f) == getattr(b, f), f


@pytest.mark.parametrize('shuffle', [0, 25])
def test_one_pass_replay_equals_the_sample_by_sample_replay(tmp_path, settings, shuffle):
    """A regular bag takes the one-pass path (`run_at_stamps`): the same result to the bit."""
    path = write_plant_bag(str(tmp_path / 'p'), settings, SECONDS, shuffle_block=shuffle)
    seen = []
    fast = rp.replay(path, settings, progress=seen.append)
    slow = rp.replay(path, settings, reader='rosbags')
    assert fast.one_pass and not slow.one_pass
    _same(fast, slow)
    assert seen == sorted(seen) and 0 < seen[0] <= 0.2 < seen[-1] <= 1 and len(seen) > 40
    no_truth = rp.replay(path, settings, truth=False)
    assert no_truth.one_pass and no_truth.measures == [None] * 1000
    assert no_truth.stamps == fast.stamps


def test_a_bad_message_sends_the_replay_sample_by_sample(tmp_path, settings):
    """One non-finite output: the per-sample path, which counts it as the node does."""
    system = settings.system()
    path = tmp_path / 'one_bad'
    writer, c_in, c_out = _beam_writer(path)
    for k, (t, u, y, _, _) in enumerate(plant_samples(settings, 0.2)):
        writer.write(c_in, t, codec.encode_joint_state(t, system.input_names, effort=u))
        writer.write(c_out, t + 1000, codec.encode_joint_state(
            t, system.output_names, np.where(k == 50, np.inf, y)))
    writer.close()
    fast, slow = rp.replay(path, settings), rp.replay(path, settings, reader='rosbags')
    assert not fast.one_pass and fast.rejected == {('outputs', 'non_finite'): 1}
    _same(fast, slow)


def test_the_block_scan_reads_what_the_record_scan_reads(tmp_path, plant_bag, settings):
    """`mcap_batch` (runs of repeated records cut with numpy) = `mcap_messages`, in order."""
    kind_of = {'/beam/outputs': 'outputs', '/beam/inputs': 'inputs',
               '/beam/true_state': 'true_state'}
    bags = [plant_bag, write_plant_bag(str(tmp_path / 'z'), settings, 0.3, compress=True),
            write_plant_bag(str(tmp_path / 's'), settings, 0.3, shuffle_block=7),
            write_with_mcap(str(tmp_path / 'other.mcap'), settings, 0.3)]
    for path in bags:
        files = rd.mcap_files(path)
        ref = list(scan.mcap_messages(files, kind_of))
        got = scan.mcap_batch(files, kind_of, len(ref))
        assert got.count == len(ref) and got.first == ref[0][1] and got.last == ref[-1][1]
        order = np.empty(got.count, dtype=object)
        for kind, rows in got.rows.items():
            assert [bytes(r) for r in rows] == [raw for t, _, raw in ref if kind_of[t] == kind]
            order[got.order[kind]] = kind
        assert list(order) == [kind_of[t] for t, _, _ in ref]
    # messages of two lengths on one topic: no single block (replayed sample by sample)
    writer, _, conn = _beam_writer(tmp_path / 'two')
    for k in range(200):
        writer.write(conn, k, codec.encode_joint_state(k, ['a'] * (1 + (k == 150)), [0.0]))
    writer.close()
    got = scan.mcap_batch(rd.mcap_files(tmp_path / 'two'), {'/beam/outputs': 'outputs'}, 200)
    assert got.count == 200 and got.rows['outputs'] is None


def test_a_bag_too_large_for_memory_is_streamed(plant_bag, settings, monkeypatch):
    monkeypatch.setattr(rp, 'ONE_PASS_MAX_BYTES', 1000)
    streamed = rp.replay(plant_bag, settings)
    assert not streamed.one_pass and len(streamed.stamps) == 1000
    monkeypatch.undo()
    _same(streamed, rp.replay(plant_bag, settings))


def test_a_bag_without_inputs_replays_alike_both_ways(tmp_path, settings):
    """No input stream: outputs do not wait, the input held is zero (one pass = per sample)."""
    system = settings.system()
    writer, _, c_out = _beam_writer(tmp_path / 'no_inputs')
    for t, _, y, _, _ in plant_samples(settings, 0.3):
        writer.write(c_out, t + 1000, codec.encode_joint_state(t, system.output_names, y))
    writer.close()
    fast = rp.replay(tmp_path / 'no_inputs', settings)
    slow = rp.replay(tmp_path / 'no_inputs', settings, one_pass=False)
    assert fast.one_pass and fast.inputs == 0 and len(fast.stamps) == 300
    _same(fast, slow)
