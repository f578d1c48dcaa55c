"""
The documentation tells the truth.

The harness example runs, every parameter is documented, and the README
stays a front door whose links lead somewhere.
"""

import os
import re
import subprocess
import sys

from beam_observer.config.settings import SCHEMA

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
README = open(os.path.join(ROOT, 'README.md')).read()
# Where the long sections live (README "Where to read on").
PARAMETERS = open(os.path.join(ROOT, 'docs', 'parameters.md')).read()
ROS_NODES = open(os.path.join(ROOT, 'docs', 'ros_nodes.md')).read()
# The front door stays short (issue 20: at most 350 lines).
README_MAX_LINES = 350


def test_every_parameter_is_documented():
    missing = [p.name for p in SCHEMA if f'`{p.name}`' not in PARAMETERS]
    assert not missing, missing


def test_readme_is_short_and_its_links_lead_to_files():
    assert len(README.splitlines()) <= README_MAX_LINES
    links = re.findall(r'\]\(([^)#]+)(?:#[^)]*)?\)', README)
    local = [t for t in links if '://' not in t]
    assert 'docs/parameters.md' in local and 'docs/ros_nodes.md' in local
    missing = [t for t in local if not os.path.exists(os.path.join(ROOT, t))]
    assert not missing, missing


def test_readme_harness_example_runs(tmp_path):
    """Copy the documented conftest + test exactly as a user would and run pytest on them."""
    block = re.search(r'A test a user would copy:\s*```python\n(.*?)```', ROS_NODES,
                      re.S).group(1)
    conftest, test = block.split('# test_my_controller.py\n')
    (tmp_path / 'conftest.py').write_text(conftest.replace('# conftest.py\n', ''))
    (tmp_path / 'test_my_controller.py').write_text(test)
    proc = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                           str(tmp_path)], capture_output=True, text=True, cwd=tmp_path,
                          timeout=300, env={k: v for k, v in os.environ.items()
                                            if k != 'PYTEST_ADDOPTS'})   # colcon test's
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert '1 passed' in proc.stdout
