"""The README tells the truth: its example test runs, and every parameter is documented."""

import os
import re
import subprocess
import sys

from beam_observer.config.settings import SCHEMA

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
README = open(os.path.join(ROOT, 'README.md')).read()


def test_every_parameter_is_in_the_readme():
    missing = [p.name for p in SCHEMA if f'`{p.name}`' not in README]
    assert not missing, missing


def test_readme_harness_example_runs(tmp_path):
    """Copy the README's conftest + test exactly as a user would and run pytest on them."""
    block = re.search(r'A test a user would copy:\s*```python\n(.*?)```', README, re.S).group(1)
    conftest, test = block.split('# test_my_controller.py\n')
    (tmp_path / 'conftest.py').write_text(conftest.replace('# conftest.py\n', ''))
    (tmp_path / 'test_my_controller.py').write_text(test)
    proc = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                           str(tmp_path)], capture_output=True, text=True, cwd=tmp_path,
                          timeout=300, env={k: v for k, v in os.environ.items()
                                            if k != 'PYTEST_ADDOPTS'})   # colcon test's
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert '1 passed' in proc.stdout
