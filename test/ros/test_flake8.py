# Copyright 2017 Open Source Robotics Foundation, Inc.
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

import subprocess
import sys

from ament_flake8.main import main_with_errors
import pytest

# The template's check, main_with_errors(argv=[]) on the package root, run in a fresh
# interpreter: flake8 forks worker processes, and a fork of this pytest process, in which
# ROS tests ran before (their DDS threads and locks), can hang for good (seen in colcon
# test: the forked workers sat idle until the 900 s pytest timeout).
CHECK = ('import sys\n'
         f'from {main_with_errors.__module__} import main_with_errors\n'
         'rc, errors = main_with_errors(argv=[])\n'
         'print("\\n".join(errors))\n'
         'sys.exit(rc)\n')


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    proc = subprocess.run([sys.executable, '-c', CHECK], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, \
        'Found code style errors / warnings:\n' + proc.stdout + proc.stderr
