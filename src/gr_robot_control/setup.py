from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'gr_robot_control'


def _tree(src, dest):
    """(install dir, files) pairs for every file below src, installed below share/<pkg>/dest."""
    pairs = []
    for root, _dirs, files in os.walk(src, followlinks=True):
        paths = [os.path.join(root, f) for f in files if not f.endswith('.pyc')]
        if paths:
            rel = os.path.relpath(root, src)
            pairs.append((os.path.normpath(os.path.join('share', package_name, dest, rel)), paths))
    return pairs


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ] + _tree('config', 'config'),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='gr-robot developers',
    maintainer_email='gr-robot@example.org',
    description=(
        'The differential-drive controller enforcing a.v = 0 with k(r) and v(r) tables, and '
        'the vehicle it drives: the vehicle link, its driver and the firmware emulator.'
    ),
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'controller = gr_robot_control.nodes.controller:main',
            'vehicle_link = gr_robot_control.nodes.vehicle_link:main',
            'calibration_run = gr_robot_control.nodes.calibration_run:main',
            'gr-calibration-run = gr_robot_control.nodes.calibration_run:main',
            'gr-vehicle-emulator = gr_robot_control.cli.vehicle_emulator:main',
            'gr-estop = gr_robot_control.cli.estop:main',
        ],
    },
)
