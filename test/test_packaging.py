"""
Packaging and tooling: what importing the package does, the console scripts, pytest's setup.

* ``import beam_observer`` leaves the caller's environment alone; the programs the
  package installs set one BLAS thread before numpy is imported (`beam_observer.blas`).
* pytest's configuration (setup.cfg), which ``make test`` and ``colcon test`` share:
  unknown markers are errors, ``slow`` tests run only when selected.
* ``CHANGELOG.rst`` in the format ``catkin_generate_changelog`` keeps.
"""

import configparser
import json
import os
import re
import subprocess
import sys

from beam_observer import blas

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _clean_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in blas.VARIABLES}
    env.update(extra)
    return env


def _python(code, env):
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=env, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_import_beam_observer_leaves_the_environment_alone():
    """The package and its ROS-free modules set no variable (it did: the three BLAS ones)."""
    code = ('import json, os; before = dict(os.environ); '
            'import beam_observer, beam_observer.config.settings, beam_observer.core.observer; '
            'print(json.dumps({k: v for k, v in os.environ.items() if before.get(k) != v}))')
    assert _python(code, _clean_env()) == {}


def test_blas_module_sets_one_thread_before_numpy_and_respects_the_user():
    code = ('import json, os, sys; import beam_observer.blas as b; '
            'print(json.dumps([{v: os.environ.get(v) for v in b.VARIABLES}, '
            "'numpy' in sys.modules]))")
    values, numpy_loaded = _python(code, _clean_env(OMP_NUM_THREADS='4'))
    assert values == {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '4',
                      'MKL_NUM_THREADS': '1'} and not numpy_loaded
    # once numpy is loaded the variables would do nothing: then nothing is set
    import numpy  # noqa: F401
    env = {}
    assert blas.limit(env) == () and env == {}


def test_console_scripts_set_one_thread_before_the_program_imports_numpy():
    """Each entry point runs its module's ``main`` with the variables set and numpy unloaded."""
    code = ('import json, os, sys, types\n'
            'from beam_observer import entry\n'
            'seen = {}\n'
            'for script, module in (("plant_node", "beam_observer.ros.plant_node"),\n'
            '                       ("observer_node", "beam_observer.ros.observer_node"),\n'
            '                       ("monitor_node", "beam_observer.ros.monitor_node"),\n'
            '                       ("controller_node", "beam_observer.ros.controller_node"),\n'
            '                       ("composed_node", "beam_observer.ros.composed"),\n'
            '                       ("cli", "beam_observer.cli")):\n'
            '    fake = types.ModuleType(module)\n'
            '    fake.main = lambda s=script: seen.setdefault(s, [\n'
            '        os.environ.get("OPENBLAS_NUM_THREADS"), "numpy" in sys.modules]) and 7\n'
            '    sys.modules[module] = fake\n'
            '    assert getattr(entry, script)() == 7\n'
            'print(json.dumps(seen))\n')
    seen = _python(code, _clean_env())
    assert seen == {s: ['1', False] for s in ('plant_node', 'observer_node', 'monitor_node',
                                              'controller_node', 'composed_node', 'cli')}
    with open(os.path.join(ROOT, 'setup.py')) as fh:
        scripts = re.findall(r"'([\w-]+) = ([\w.]+):(\w+)'", fh.read())
    assert sorted(scripts) == sorted([('plant_node', 'beam_observer.entry', 'plant_node'),
                                      ('observer_node', 'beam_observer.entry', 'observer_node'),
                                      ('monitor_node', 'beam_observer.entry', 'monitor_node'),
                                      ('controller_node', 'beam_observer.entry',
                                       'controller_node'),
                                      ('composed_node', 'beam_observer.entry', 'composed_node'),
                                      ('beam-observer', 'beam_observer.entry', 'cli')])


def _pytest(tmp_path, *args):
    """
    Run pytest with the repository's setup.cfg on the files in `tmp_path`.

    Without ``PYTEST_ADDOPTS``: ``colcon test`` passes its options (``--junit-xml``,
    ``--pytest-args``) to the pytest it runs in that variable, and they are not
    for this inner run.
    """
    env = {k: v for k, v in os.environ.items() if k != 'PYTEST_ADDOPTS'}
    proc = subprocess.run([sys.executable, '-m', 'pytest', '-c', os.path.join(ROOT, 'setup.cfg'),
                           '--rootdir', str(tmp_path), '-p', 'no:cacheprovider', '-v',
                           *args, str(tmp_path)], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path, env=env)
    return proc.returncode, proc.stdout + proc.stderr


def test_a_misspelt_marker_is_an_error(tmp_path):
    (tmp_path / 'test_typo.py').write_text(
        'import pytest\n\n\n@pytest.mark.slwo\ndef test_x():\n    pass\n')
    code, out = _pytest(tmp_path)
    assert code != 0 and "'slwo' not found in `markers` configuration option" in out, out


def test_slow_tests_run_only_when_selected(tmp_path):
    """No ``-m`` (as ``colcon test`` runs pytest): slow ones deselected; ``-m slow``: only them."""
    (tmp_path / 'test_m.py').write_text(
        'import pytest\n\n\n@pytest.mark.slow\ndef test_long():\n    pass\n\n\n'
        'def test_short():\n    pass\n')
    code, out = _pytest(tmp_path)
    assert code == 0 and 'test_short PASSED' in out and 'test_long' not in out, out
    assert '1 passed, 1 deselected' in out, out
    code, out = _pytest(tmp_path, '-m', 'slow')
    assert code == 0 and 'test_long PASSED' in out and 'test_short' not in out, out
    code, out = _pytest(tmp_path, '-m', '')
    assert code == 0 and '2 passed' in out, out
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(ROOT, 'setup.cfg'))
    slow = [line for line in cfg['tool:pytest']['markers'].splitlines()
            if line.startswith('slow:')]
    assert slow and 'make soak' in slow[0] and 'left out by make test' in slow[0], slow


def test_a_hanging_test_fails_at_the_timeout_instead_of_holding_the_run(tmp_path):
    """
    setup.cfg's ``timeout`` (pytest-timeout) bounds every test, ``colcon test``'s too.

    The plugin must be loaded (else pytest ignores the option with a warning), the
    configured bound must leave the longest tests room and stay below a quarter of an
    hour, and a test that hangs must fail at it (here with ``-o timeout=2``).
    """
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(ROOT, 'setup.cfg'))
    assert 300 <= float(cfg['tool:pytest']['timeout']) <= 900
    (tmp_path / 'test_hang.py').write_text(
        'import time\n\n\ndef test_hangs():\n    time.sleep(60)\n')
    code, out = _pytest(tmp_path, '-o', 'timeout=2')
    assert code != 0 and 'Timeout' in out and 'test_hangs FAILED' in out, out
    assert 'Unknown config option: timeout' not in out, out


def test_changelog_has_this_version():
    """``CHANGELOG.rst`` as ROS packages keep it: a title, then one section per version."""
    with open(os.path.join(ROOT, 'CHANGELOG.rst')) as fh:
        text = fh.read()
    lines = text.splitlines()
    assert lines[0] == lines[2] == '^' * len(lines[1])
    assert lines[1] == 'Changelog for package beam_observer'
    with open(os.path.join(ROOT, 'setup.py')) as fh:
        version = re.search(r"version='([\d.]+)'", fh.read()).group(1)
    headings = re.findall(r'^(\S.*)\n(-+)$', text, re.M)
    assert headings and all(len(title) == len(bar) for title, bar in headings), headings
    titles = [title for title, _ in headings]
    assert titles[0] == 'Forthcoming' or titles[0].startswith(version + ' ('), titles
    assert any(t.startswith(version + ' (') for t in titles), titles
