from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'beam_observer'

setup(
    name=package_name,
    version='0.1.0',
    # the package and its layers (core, config, studies, ros): colcon build installs these
    packages=find_packages(include=['beam_observer', 'beam_observer.*']),
    data_files=[
        ('share/ament_index/resource_index/packages',
            ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'),
            glob(os.path.join('config', '*.yaml'))),
        (os.path.join('share', package_name, 'launch'),
            glob(os.path.join('launch', '*.launch.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='beam_observer developers',
    maintainer_email='maintainers@beam-observer.org',
    description=(
        'Real-time modal state estimation of a vibrating flexible beam '
        'carrying a rigid body on a spring (Zuyev-Kalosha observer).'
    ),
    license='Apache-2.0',
    # colcon test runs pytest when setup.py names it as a test dependency
    extras_require={'test': ['pytest']},
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            # through beam_observer.entry: one BLAS thread before numpy is imported
            'plant_node = beam_observer.entry:plant_node',
            'observer_node = beam_observer.entry:observer_node',
            'monitor_node = beam_observer.entry:monitor_node',
            'controller_node = beam_observer.entry:controller_node',
            'composed_node = beam_observer.entry:composed_node',
            'beam-observer = beam_observer.entry:cli',
        ],
    },
)
