"""`make demo`'s program, shortened: three processes, progress lines, summary, plot, exit 0."""

import math
import os
import re
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))


def test_demo_runs_reports_and_stops_everything(ros_environment, tmp_path):
    plot = tmp_path / 'demo_error.png'
    proc = subprocess.run(
        [sys.executable, '-m', 'beam_observer.ros.demo', '--config',
         os.path.join(ROOT, 'config', 'beam.yaml'), '--t-end', '4', '--plot', str(plot)],
        capture_output=True, text=True, timeout=240, cwd=ROOT)
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr
    assert f'ROS_DOMAIN_ID={ros_environment}' in out
    progress = re.findall(r't = +([\d.]+) s +\|\|e\|\|\^2 = +([\d.e+-]+) +orders fallen +([\d.]+)',
                          out)
    # one line per simulated second, at the first matched estimate at or after it (a loaded
    # machine drops some: 2151 of 4000 were matched in one run, so a line may read 2.1).
    # The first match can come late: at start-up the reliable input stream may wait for a
    # repair (first match at 2.8 s in one CI run), and the observer for its inputs.
    times = [float(t) for t, _, _ in progress]
    assert len(times) >= 2 and times[-1] >= 4.0, out
    # the plant starts only once the observer and the monitor subscribe (issue 23.1,
    # plant.wait_for_subscribers): the first line is the paper's start, t = 0
    assert times[0] == 0.0, out
    assert all(math.floor(t) <= t < math.floor(t) + 0.5 for t in times[1:]), out
    assert [math.floor(t) for t in times] == list(range(math.floor(times[0]),
                                                        math.floor(times[-1]) + 1)), out
    # the error falls (the sampled observer, gamma = 6, N = 16: about an order per second;
    # more than half of that asked, from the first line)
    fallen = float(progress[-1][2]) - float(progress[0][2])
    assert fallen > 0.5 * (times[-1] - times[0]), out
    # the realistic plant (plant.modes: 100): the whole error is reported beside ||e||^2
    whole = re.findall(r'orders fallen +[\d.]+ +state_error_sq = +([\d.e+-]+)', out)
    assert len(whole) == len(times) and all(float(w) > 0 for w in whole), out
    summary = out[out.index('--- summary ---'):]
    assert re.search(r'floor \(median of the last third\): \|\|e\|\|\^2 = [\d.e+-]+ .*'
                     r'state_error_sq = [\d.e+-]+; share of state_error_sq beyond mode N: '
                     r'[\d.e+-]+', summary), summary
    span, wall = map(float, re.search(r'simulated ([\d.]+) s in ([\d.]+) s wall', summary)
                     .groups())
    # the lines print t to 0.1 s (t = 2.54 reads 2.5), and the first line is at or after
    # the first match: the span is at least the printed one less a rounding step each end
    assert times[-1] - times[0] - 0.1 <= span <= 4.5 and wall > 0, summary
    assert re.search(r'observer rate: [\d.]+ Hz achieved \(sim time\), [\d.]+ Hz wall, '
                     r'1000(\.0)? Hz requested', summary), summary
    assert 'processes stopped with exit codes [0, 0, 0]' in summary
    # the summary counts the orders from the true start, beside the offline twin's floor
    assert re.search(r'first matched error at t = 0\.000 s: \|\|e\|\|\^2 = [\d.e+-]+; the '
                     r"paper's start", summary), summary
    assert 'the live record misses the start' not in summary, summary
    offline = re.search(r'offline \(.*\): floor \|\|e\|\|\^2 = ([\d.e+-]+), ([\d.]+) orders',
                        summary)
    assert offline and float(offline.group(1)) > 0, summary
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_demo_refuses_a_real_time_factor_the_plant_would_refuse(capsys):
    """``--rtf`` is checked against plant.real_time_factor's range: exit 2, one line."""
    import pytest

    from beam_observer.ros.demo import _parse
    assert _parse(['--rtf', '0.5']).rtf == 0.5
    for bad in ('0', '-1', 'nan', 'inf', '1e9', 'x' * 5000):
        with pytest.raises(SystemExit) as exit_:
            _parse(['--rtf', bad])
        assert exit_.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith('beam-observer demo: error: argument --rtf:') and len(err) < 300
        assert 'expected a number in 0.001 .. 1000' in err or 'float' in err
