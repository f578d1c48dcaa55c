"""
package.xml declares the rosdep key of every third-party import (and nothing unused).

``rosdep install --from-paths src`` installs what package.xml names and nothing else,
so an import without its key works here (requirements.txt has it) and breaks for a ROS
user.  The imports are read with `ast` from the sources (every ``import`` statement,
also those inside functions); those inside ``try: ... except ImportError`` are optional.
"""

import ast
import glob
import os
import sys
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: Import name -> rosdep key.  A ROS package's key is its own name.
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'pytest': 'python3-pytest',
    'hypothesis': 'python3-hypothesis',
    'mpmath': 'python3-mpmath',
    'zstandard': 'python3-zstandard',
    'lz4': 'python3-lz4',
    **{name: name for name in (
        'rclpy', 'builtin_interfaces', 'std_msgs', 'sensor_msgs', 'geometry_msgs',
        'diagnostic_msgs', 'visualization_msgs', 'rosgraph_msgs', 'rcl_interfaces', 'std_srvs',
        'ament_index_python', 'launch', 'launch_ros', 'ament_flake8', 'ament_pep257',
        'lifecycle_msgs')},
}

#: Declared without an import, and why.
NOT_IMPORTED = {
    'ros2launch': 'the `ros2 launch` command that runs launch/*.launch.py',
    'python3-pytest-timeout': "the plugin behind setup.cfg's per-test timeout (never "
                              'imported: pytest loads it)',
}

#: Imported but deliberately not declared, and why.
NOT_DECLARED = {
    'pyinstrument': 'the profiles of `make bench` only (no rosdep key; the quick bench '
                    'smoke test never profiles, bench_profiles.py runs without it)',
    'rosbags': 'beam-observer replay/record/play: no rosdep key exists (rosdistro has none); '
               'pip install rosbags (requirements.txt)',
    'mcap': 'beam-observer replay reads MCAP through it (recorded/reader.py): no rosdep key '
            'exists, as for rosbags; pip install mcap (requirements.txt)',
    'mcap_ros2': 'the bag tests only (mcap-ros2-support); no rosdep key',
}

#: Run by a user (exec_depend); the rest is test code (test_depend is enough).
RUNTIME = ('beam_observer/**/*.py', 'launch/*.py')
TESTS = ('test/**/*.py', 'bench/*.py', 'beam_observer/testing.py')


def declared(package_xml):
    """Return ``{tag: set of keys}`` of a package.xml's text (format 3)."""
    root = ET.fromstring(package_xml)
    tags = ('depend', 'exec_depend', 'test_depend', 'build_depend', 'buildtool_depend')
    return {tag: {e.text.strip() for e in root.findall(tag)} for tag in tags}


def _optional(tree):
    """Ids of the import nodes inside a ``try`` that catches ImportError."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ('ImportError',
                                                               'ModuleNotFoundError')
                for h in node.handlers):
            ids.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return ids


def third_party_imports(paths, local=()):
    """
    Return ``{top-level module: [files]}`` of the non-stdlib, non-local imports of `paths`.

    Parameters
    ----------
    paths : iterable of str
        Python files.
    local : iterable of str
        Module names that are files of this repository (``fem_reference``, ``harness``).

    """
    skip = set(sys.stdlib_module_names) | {'beam_observer', *local}
    found = {}
    for path in paths:
        with open(path) as fh:
            tree = ast.parse(fh.read(), path)
        optional = _optional(tree)
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in skip:
                    found.setdefault(top, []).append(os.path.relpath(path, ROOT))
    return found


def problems(package_xml, runtime_imports, test_imports):
    """
    Compare a package.xml with the imports; return one line per problem (empty: agree).

    Parameters
    ----------
    package_xml : str
        Its text.
    runtime_imports, test_imports : dict
        From `third_party_imports`: the code a user runs, and the tests.

    """
    deps = declared(package_xml)
    run = deps['depend'] | deps['exec_depend']
    anywhere = run | deps['test_depend']
    out = []
    used = set()
    for imports, allowed, tag in ((runtime_imports, run, 'exec_depend'),
                                  (test_imports, anywhere, 'test_depend')):
        for module, files in sorted(imports.items()):
            if module in NOT_DECLARED:
                continue
            key = ROSDEP_KEYS.get(module)
            if key is None:
                out.append(f'import {module} ({files[0]}): no rosdep key in ROSDEP_KEYS')
                continue
            used.add(key)
            if key not in allowed:
                out.append(f'import {module} ({files[0]}): <{tag}>{key}</{tag}> missing')
    for key in sorted(anywhere - used - set(NOT_IMPORTED)):
        out.append(f'{key} is declared but nothing imports it')
    return out


def _files(patterns):
    return sorted({p for pat in patterns for p in glob.glob(os.path.join(ROOT, pat),
                                                            recursive=True)})


def _local_modules():
    return {os.path.splitext(os.path.basename(p))[0]
            for p in _files(('test/**/*.py', 'bench/*.py'))}


def test_package_xml_declares_every_import():
    runtime = set(_files(RUNTIME)) - set(_files(TESTS))
    local = _local_modules()
    with open(os.path.join(ROOT, 'package.xml')) as fh:
        text = fh.read()
    found = problems(text, third_party_imports(runtime, local),
                     third_party_imports(_files(TESTS), local))
    assert found == [], '\n'.join(found)


def test_package_xml_is_format_3_with_the_setup_py_version():
    root = ET.parse(os.path.join(ROOT, 'package.xml')).getroot()
    assert root.get('format') == '3' and root.findtext('name') == 'beam_observer'
    with open(os.path.join(ROOT, 'setup.py')) as fh:
        assert f"version='{root.findtext('version')}'" in fh.read()
    assert root.find('export').findtext('build_type') == 'ament_python'


PACKAGE_XML_BEFORE = """<?xml version="1.0"?>
<package format="3">
  <name>beam_observer</name>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>
</package>
"""


def test_the_check_names_an_undeclared_import(tmp_path):
    """Issue 10.2's case: hypothesis, mpmath and matplotlib imported but not declared."""
    node = tmp_path / 'node.py'
    node.write_text('import numpy as np\nimport rclpy\n\n\ndef plot():\n'
                    '    import matplotlib.pyplot as plt\n    return plt, np, rclpy\n')
    test = tmp_path / 'test_x.py'
    test.write_text('from hypothesis import given\nimport mpmath\nimport pytest\n'
                    'import fem_reference\nimport yaml\n'
                    'try:\n    import pyinstrument\nexcept ImportError:\n    pass\n')
    found = problems(PACKAGE_XML_BEFORE, third_party_imports([str(node)]),
                     third_party_imports([str(test)], local={'fem_reference'}))
    assert [line.split(': ', 1)[1] for line in found] == [
        '<exec_depend>python3-matplotlib</exec_depend> missing',
        '<test_depend>python3-hypothesis</test_depend> missing',
        '<test_depend>python3-mpmath</test_depend> missing'], found
    # a runtime import declared only as a test dependency is not enough
    found = problems(PACKAGE_XML_BEFORE.replace('<exec_depend>python3-yaml',
                                                '<test_depend>python3-yaml')
                     .replace('python3-yaml</exec_depend>', 'python3-yaml</test_depend>'),
                     third_party_imports([str(tmp_path / 'node.py')]) | {'yaml': ['n.py']},
                     {})
    assert 'import yaml (n.py): <exec_depend>python3-yaml</exec_depend> missing' in found
    # an import with no known key, and a key nothing imports
    found = problems(PACKAGE_XML_BEFORE, {'pandas': ['a.py']}, {})
    assert found[0] == 'import pandas (a.py): no rosdep key in ROSDEP_KEYS'
    assert 'python3-pytest is declared but nothing imports it' in found
