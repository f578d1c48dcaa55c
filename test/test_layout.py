"""
The folders are the layers, and imports go down only (README.md, "Layout").

``core`` (real-time mathematics) imports nothing of the package above it;
``config`` imports the core; ``studies`` import the core; ``recorded`` (bags
without ROS) imports the core and the config; ``ros`` may import all four.
Nothing but ``ros`` and the programs and pytest plugin (``cli``, a package by
command family; ``entry``; ``testing``) imports ROS, and the CLI only inside
the function of a ROS command. Checked twice: statically (every ``import``
statement of every module, read with `ast`, so a lazy import counts), and by
importing the ROS-free layers and the CLI in a fresh interpreter and looking
at ``sys.modules`` (so an import done by an earlier test cannot hide one).
These tests need no ROS themselves: they run in ``make test-core`` too.
"""

import ast
import glob
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(ROOT, 'beam_observer')

#: Layer -> the layers of the package it may import (besides itself).
ALLOWED = {
    'core': set(),
    'config': {'core'},
    'studies': {'core'},
    'recorded': {'core', 'config'},
    'ros': {'core', 'config', 'studies', 'recorded', 'blas'},
}
#: Top-level modules of ROS 2 (rclpy, the message and interface packages, ament tools).
ROS_MODULES = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'rosgraph_msgs', 'std_msgs',
               'sensor_msgs', 'diagnostic_msgs', 'visualization_msgs', 'geometry_msgs',
               'ament_index_python', 'launch', 'launch_ros', 'rosidl_runtime_py',
               'rpyutils', 'ament_flake8', 'ament_pep257'}
#: What importing the ROS-free layers and the CLI must leave out of ``sys.modules``.
ROS_FREE = ('core', 'config', 'studies', 'recorded')
#: The programs that are packages (``cli``: one module per command family).  A program sits
#: above every layer, like the top-level modules: it may import any of them (``ros`` only
#: inside the function that runs a ROS command), and no layer imports it.
PROGRAMS = ('cli',)


def _is_ros(module):
    top = module.split('.')[0]
    return top in ROS_MODULES or top.endswith(('_msgs', '_srvs'))


def imports(path):
    """Return the absolute module names every ``import`` statement of `path` names."""
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read(), path)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # ``from beam_observer.ros import runner`` imports beam_observer.ros.runner
            out += [f'{node.module}.{alias.name}' for alias in node.names]
    return out


def layer_of(module):
    """``beam_observer.core.beam`` -> ``core``; a top-level module is its own layer."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else None


def violations(path, layer):
    """Return one line per import of `path` (in `layer`) that breaks the rule."""
    out = []
    for name in imports(path):
        if layer in ROS_FREE and _is_ros(name):
            out.append(f'{os.path.relpath(path, ROOT)} imports {name} (ROS)')
        if name.startswith('beam_observer.'):
            target = layer_of(name)
            if target != layer and target not in ALLOWED[layer]:
                out.append(f'{os.path.relpath(path, ROOT)} ({layer}) imports {name} ({target})')
    return out


def _modules(layer):
    return sorted(glob.glob(os.path.join(PACKAGE, layer, '*.py')))


def test_every_module_is_in_a_layer():
    """Only the programs and the plugin stay at the top; no other folder appears."""
    top = sorted(os.path.basename(p) for p in glob.glob(os.path.join(PACKAGE, '*.py')))
    assert top == ['__init__.py', '__main__.py', 'blas.py', 'entry.py', 'testing.py']
    folders = sorted(d for d in os.listdir(PACKAGE) if os.path.isfile(
        os.path.join(PACKAGE, d, '__init__.py')))
    assert folders == sorted([*ALLOWED, *PROGRAMS])


def test_no_layer_imports_a_program(tmp_path):
    """``cli`` is a program, not a layer: no layer, not even ``ros``, may import it."""
    assert layer_of('beam_observer.cli.model') == 'cli'
    bad = tmp_path / 'bad.py'
    bad.write_text('from beam_observer.cli import main\nimport beam_observer.cli.recorded\n')
    for layer in ALLOWED:
        assert len(violations(str(bad), layer)) == 2, layer


def module_level_ros_imports(path):
    """Return the ROS modules (and ``beam_observer.ros``) `path` imports at module level."""
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read(), path)
    names = []
    for node in tree.body:
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return [n for n in names if _is_ros(n) or n.startswith('beam_observer.ros')]


def test_the_cli_imports_ros_only_inside_a_function(tmp_path):
    """A ROS import of ``cli/`` sits in the function of its command (record, play)."""
    found = [f'{os.path.basename(p)}: {n}' for p in _modules('cli')
             for n in module_level_ros_imports(p)]
    assert len(_modules('cli')) >= 4 and found == [], '\n'.join(found)
    probe = tmp_path / 'probe.py'
    probe.write_text('import rclpy\nfrom beam_observer.ros import runner\n'
                     'def f():\n    from beam_observer.ros import record_play\n')
    assert module_level_ros_imports(str(probe)) == ['rclpy', 'beam_observer.ros']


@pytest.mark.parametrize('layer', sorted(ALLOWED))
def test_imports_go_down_only(layer):
    found = [line for path in _modules(layer) for line in violations(path, layer)]
    assert found == [], '\n'.join(found)


def test_the_static_check_sees_a_lazy_ros_import_and_an_upward_import(tmp_path):
    """The rule is not vacuous: an import inside a function, and core -> studies, are caught."""
    bad = tmp_path / 'bad.py'
    bad.write_text('def f():\n    import rclpy\n    from beam_observer.studies.atlas import x\n'
                   '    from beam_observer.ros import runner\n    return rclpy, x, runner\n')
    assert len(violations(str(bad), 'core')) == 3
    assert violations(str(bad), 'ros') == []


def test_tests_outside_test_ros_import_no_ros():
    """Everything that needs ROS is under ``test/ros/``; the rest runs without it."""
    here = os.path.dirname(os.path.abspath(__file__))
    found = [f'{os.path.basename(path)} imports {name}'
             for path in sorted(glob.glob(os.path.join(here, '*.py')))
             for name in imports(path)
             if _is_ros(name) or name.startswith(('beam_observer.ros', 'beam_observer.testing'))]
    assert found == [], '\n'.join(found)


def loaded_ros_modules(modules):
    """Import `modules` in a fresh interpreter; return the ROS modules then in ``sys.modules``."""
    code = ('import importlib, json, sys\n'
            f'for name in {list(modules)!r}:\n'
            '    importlib.import_module(name)\n'
            'print(json.dumps(sorted(sys.modules)))\n')
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [m for m in json.loads(proc.stdout.splitlines()[-1]) if _is_ros(m)]


def ros_free_modules():
    """Every module of core, config, studies, recorded, the package, CLI and ``__main__``."""
    names = ['beam_observer', 'beam_observer.cli', 'beam_observer.entry', 'beam_observer.blas']
    for layer in (*ROS_FREE, *PROGRAMS):
        names += [f'beam_observer.{layer}.' + os.path.splitext(os.path.basename(p))[0]
                  for p in _modules(layer) if not p.endswith('__init__.py')]
    return names


def test_importing_core_studies_config_and_cli_loads_no_rclpy():
    modules = ros_free_modules()
    assert 'beam_observer.core.observer' in modules and 'beam_observer.config.settings' in modules
    assert 'beam_observer.cli.recorded' in modules
    assert len(modules) >= 25
    assert loaded_ros_modules(modules) == []


def test_the_import_check_sees_rclpy(tmp_path):
    """The fresh-interpreter check is not vacuous where rclpy exists: it reports rclpy."""
    pytest.importorskip('rclpy')
    assert 'rclpy' in loaded_ros_modules(['beam_observer.ros.runner', 'rclpy'])


def test_setup_installs_every_layer():
    """``colcon build`` installs what setup.py's ``packages`` lists: every subpackage."""
    code = ('import json, setuptools, sys\n'
            'kw = {}\n'
            'setuptools.setup = lambda **k: kw.update(k)\n'
            "exec(open('setup.py').read())\n"
            "print(json.dumps(sorted(kw['packages'])))\n")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    # every folder with an __init__.py, found on disk (a layer may have subpackages)
    found = sorted(os.path.relpath(os.path.dirname(f), ROOT).replace(os.sep, '.')
                   for f in glob.glob(os.path.join(PACKAGE, '**', '__init__.py'),
                                      recursive=True))
    assert {f'beam_observer.{layer}' for layer in ALLOWED} <= set(found)
    assert json.loads(proc.stdout) == found
