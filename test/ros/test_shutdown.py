"""
SIGINT and SIGTERM end the node executables quietly, with status 0, in time.

Each test starts the installed console scripts (``.venv/bin/plant_node`` ...)
as separate processes on the session's ROS domain, under both executors,
and checks what a terminal running ``ros2 launch`` sees on Ctrl-C: the exit
status, the absence of a traceback and the time from the signal to the
exit.  Two SIGINTs in quick succession are what a terminal plus launch
send; SIGINT during start-up lands while Python is still importing (once
the entry point has blocked the stop signals: ``SigBlk`` in ``/proc``).
"""

import os
import signal
import time

from beam_observer.ros.runner import EXECUTORS
from beam_observer.testing import Process, venv_executable
import pytest

CONFIG = os.path.join(os.path.dirname(__file__), '..', '..', 'config', 'beam.yaml')
# The brief's bound, plus the time to notice the exit on a loaded machine.
STOP_WITHIN = 2.0
QUIET_FAILURES = ('Traceback', 'KeyboardInterrupt', 'exiting without cleanup',
                  'rcl_trigger_guard_condition', 'Exception')


def _env(ros_environment):
    return dict(os.environ, PYTHONUNBUFFERED='1')


def start(name, executor, namespace, env, *params):
    ros_args = ['-r', f'__ns:=/{namespace}', '--params-file', CONFIG,
                '-p', f'executor:={executor}']
    for p in params:
        ros_args += ['-p', p]
    return Process([venv_executable(name), '--ros-args', *ros_args], env)


def wait_for(proc, text, timeout=60.0):
    """Wait until `text` is in the process's output; False on exit or timeout."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in proc.output():
            return True
        if proc.proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def signals_blocked(pid, timeout=30.0):
    """
    Wait until process `pid` blocks SIGINT and SIGTERM (``SigBlk`` in ``/proc/PID/status``).

    The entry point blocks them first thing (`beam_observer.ros.runner`); before
    that, during the interpreter's own start-up, a signal kills any Python
    program, and on a loaded machine that window can last longer than a fixed
    sleep.  Returns False on a timeout.
    """
    want = (1 << (signal.SIGINT - 1)) | (1 << (signal.SIGTERM - 1))
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with open(f'/proc/{pid}/status') as f:
                blocked = next(int(line.split()[1], 16) for line in f
                               if line.startswith('SigBlk:'))
        except (OSError, StopIteration):
            return False
        if blocked & want == want:
            return True
        time.sleep(0.002)
    return False


def send(proc, signals, gap=0.02):
    """Send `signals` (with `gap` s between them); return the time of the first."""
    t0 = time.monotonic()
    for i, signo in enumerate(signals):
        if i:
            time.sleep(gap)
        proc.proc.send_signal(signo)
    return t0


def assert_quiet_stop(proc, t0, what):
    """Exit status 0 within `STOP_WITHIN` s of `t0`, nothing alarming in the output."""
    rc = proc.wait(15.0)
    took = time.monotonic() - t0
    out = proc.output()
    assert rc == 0, f'{what}: exit status {rc}\n{out[-3000:]}'
    found = [s for s in QUIET_FAILURES if s in out]
    assert not found, f'{what}: {found} in the output\n{out[-3000:]}'
    assert took < STOP_WITHIN, f'{what}: exited {took:.2f} s after the signal'
    return took


@pytest.mark.parametrize('executor', EXECUTORS)
def test_stop_in_each_state(executor, ros_environment):
    """Running, stale and waiting-for-data nodes; SIGINT twice, SIGTERM."""
    env = _env(ros_environment)
    ns = f'stop_{executor}'
    plant = start('plant_node', executor, ns, env)
    observer = start('observer_node', executor, ns, env, 'observer.sensor_timeout:=0.2')
    monitor = start('monitor_node', executor, ns, env)
    lonely = start('observer_node', executor, ns + '_alone', env)      # waits for data
    procs = (plant, observer, monitor, lonely)
    try:
        assert wait_for(plant, 'plant at '), plant.output()[-2000:]
        assert wait_for(monitor, 'monitor'), monitor.output()[-2000:]
        assert wait_for(lonely, 'checks'), lonely.output()[-2000:]
        assert wait_for(observer, 'checks'), observer.output()[-2000:]
        time.sleep(2.0)
        # running: the monitor gets its error from a live pipeline
        took = {'monitor running, SIGINT x2': assert_quiet_stop(
            monitor, send(monitor, (signal.SIGINT, signal.SIGINT)), 'monitor')}
        # waiting for data: an observer with no plant
        took['observer waiting, SIGTERM'] = assert_quiet_stop(
            lonely, send(lonely, (signal.SIGTERM,)), 'waiting observer')
        # the plant ends (SIGTERM, as launch escalates); the observer goes stale
        took['plant running, SIGTERM'] = assert_quiet_stop(
            plant, send(plant, (signal.SIGTERM,)), 'plant')
        assert wait_for(observer, 'stale', 10), observer.output()[-2000:]
        took['observer stale, SIGINT x2'] = assert_quiet_stop(
            observer, send(observer, (signal.SIGINT, signal.SIGINT), gap=0.1), 'stale observer')
        print(executor, {k: round(v, 2) for k, v in took.items()})
    finally:
        for p in procs:
            p.kill()


@pytest.mark.parametrize('executor', EXECUTORS)
def test_sigint_during_start_up(executor, ros_environment):
    """A signal while Python is still importing (before the node exists) ends quietly."""
    env = _env(ros_environment)
    procs = {name: start(name, executor, f'early_{executor}', env)
             for name in ('plant_node', 'observer_node', 'monitor_node')}
    try:
        sent = {}
        for name, proc in procs.items():
            # in the imports: the entry point has blocked the signals, the node does not exist
            assert signals_blocked(proc.proc.pid), f'{name}: never blocked SIGINT/SIGTERM'
            signo = signal.SIGTERM if name == 'monitor_node' else signal.SIGINT
            sent[name] = send(proc, (signo, signal.SIGINT))
        for name, proc in procs.items():
            assert_quiet_stop(proc, sent[name], name)
            out = proc.output()
            # it really was during start-up: the node never logged its first line
            assert 'checks' not in out and 'plant at ' not in out, out[-2000:]
    finally:
        for p in procs.values():
            p.kill()


@pytest.mark.parametrize('executor', EXECUTORS)
def test_sim_time_without_clock_stops(executor, ros_environment):
    """
    ``use_sim_time`` with no ``/clock``: no ROS-time timer ever fires; SIGINT still ends it.

    (The launch-file case ``use_sim_time:=true publish_clock:=false``.)
    """
    env = _env(ros_environment)
    ns = f'noclock_{executor}'
    observer = start('observer_node', executor, ns, env, 'use_sim_time:=true')
    monitor = start('monitor_node', executor, ns, env, 'use_sim_time:=true')
    try:
        assert wait_for(observer, 'checks'), observer.output()[-2000:]
        time.sleep(1.5)     # the monitor logs nothing until it has an error to show
        assert_quiet_stop(observer, send(observer, (signal.SIGINT, signal.SIGINT), 0.005),
                          'observer')
        assert_quiet_stop(monitor, send(monitor, (signal.SIGINT,)), 'monitor')
    finally:
        observer.kill()
        monitor.kill()


def test_invalid_executor_is_refused(ros_environment):
    """``executor:=threads`` exits with status 2 and a line that names the parameter."""
    proc = start('observer_node', 'threads', 'bad_executor', _env(ros_environment))
    try:
        assert proc.wait(60) == 2
        assert 'executor' in proc.output() and 'Traceback' not in proc.output()
    finally:
        proc.kill()


def test_message_info_callback_takes_both_call_forms():
    """The events executor passes one (msg, info) tuple, the single one two arguments."""
    import inspect

    from beam_observer.ros.runner import message_info_callback
    seen = []
    callback = message_info_callback(lambda msg, info: seen.append((msg, info)))
    # rclpy reads the signature: two parameters means "pass the message info"
    params = inspect.signature(callback).parameters
    assert list(params) == ['msg', 'info']
    with pytest.raises(TypeError):
        inspect.signature(callback).bind(object())
    callback('m1', {'publication_sequence_number': 1})      # SingleThreadedExecutor
    callback(('m2', {'publication_sequence_number': 2}))    # EventsExecutor (rclpy 7.1.6)
    assert seen == [('m1', {'publication_sequence_number': 1}),
                    ('m2', {'publication_sequence_number': 2})]


def test_events_falls_back_to_single_only_beside_a_fast_clock_plant():
    """Sim-time timers beside a plant publishing /clock faster than real time need single."""
    from types import SimpleNamespace

    from beam_observer.ros.runner import effective_executor
    from beam_observer.config.settings import Settings

    def node(**values):
        return SimpleNamespace(settings=Settings(values))
    fast = node(**{'plant.publish_clock': True, 'plant.real_time_factor': 50.0})
    real_time = node(**{'plant.publish_clock': True, 'plant.real_time_factor': 1.0})
    wall = node(**{'plant.publish_clock': False, 'plant.real_time_factor': 50.0})
    other = node()
    assert effective_executor('events', [other, fast]) == 'single'
    assert effective_executor('events', [other, real_time]) == 'events'
    assert effective_executor('events', [wall, other]) == 'events'
    assert effective_executor('single', [other]) == 'single'
    assert effective_executor('events', [SimpleNamespace()]) == 'events'   # no settings


@pytest.mark.parametrize('rtf, expected', [(20.0, 'single'), (1.0, 'events')])
def test_an_unconfigured_plant_gets_the_executor_it_is_given(ros_context, rtf, expected):
    """``autostart: false``: the plant's settings are not read yet; its overrides decide."""
    from beam_observer.ros.plant_node import PlantNode
    from beam_observer.ros.runner import effective_executor
    from beam_observer.testing import parameters
    node = PlantNode(context=ros_context, namespace='unconfigured_exec',
                     parameter_overrides=parameters({
                         'autostart': False, 'plant.publish_clock': True,
                         'plant.real_time_factor': rtf, 'modes': 4}))
    try:
        assert node.lifecycle_state == 'unconfigured'
        assert effective_executor('events', [node]) == expected
    finally:
        node.destroy_node()
