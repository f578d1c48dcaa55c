"""`make demo-control`'s program, shortened: open loop, then the four nodes; energies, plot."""

import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))


@pytest.mark.parametrize('composed', [True, False], ids=['composed_node', 'processes'])
def test_demo_control_prints_both_energies_and_the_controller_damps(ros_environment, tmp_path,
                                                                    composed):
    """As ``make demo-control`` (one composed_node per run), and with one process per node."""
    plot = tmp_path / 'demo_control.png'
    # 0.1x real time: the loop over DDS answers each sample within a period even on a
    # loaded machine (at 1x on two busy cores most commands came several periods late)
    proc = subprocess.run(
        [sys.executable, '-m', 'beam_observer.ros.demo', '--control', '--config',
         os.path.join(ROOT, 'config', 'beam.yaml'), '--t-end', '2', '--rtf', '0.1',
         '-p', 'plant.damping_ratio:=0.002', '-p', 'beam.damping_ratio:=0.002',
         '--plot', str(plot),
         *(['--composed'] if composed else [])],
        capture_output=True, text=True, timeout=600, cwd=ROOT)
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr
    for label in ('open loop', 'controlled'):
        lines = re.findall(label + r': t = +([\d.]+) s +E = +([\d.e+-]+) J +modes 1-4: +'
                           r'([\d.e+-]+) J', out)
        assert lines and float(lines[-1][0]) >= 2.0, out
    summary = out[out.index('--- summary'):]
    start = re.search(r'start +([\d.e+-]+) +([\d.e+-]+)', summary)
    assert start and float(start.group(1)) == float(start.group(2)) > 0, summary
    fell = re.search(r'after 2 s: controlled E fell ([\d.e+-]+)x \(modes 1-4: ([\d.e+-]+)x\); '
                     r'open loop ([\d.e+-]+)x \(modes 1-4: ([\d.e+-]+)x\)', summary)
    assert fell, summary
    closed_low, open_low = float(fell.group(2)), float(fell.group(4))
    # offline and in the harness the default design takes modes 1-4 down 1.9e3x in 2 s;
    # open loop, only zeta = 0.002 (1.17x); 10x asked
    assert closed_low > 10 and open_low < 1.5, summary
    assert re.search(r'controller_node: design: .*spectral abscissa -[\d.]+ 1/s', summary)
    codes = [0, 0] if composed else [0] * 7       # one process per run, or one per node
    assert f'processes stopped with exit codes {codes}' in summary
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
