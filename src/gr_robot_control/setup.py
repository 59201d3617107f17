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
        # The repository-wide config/ (spacetimes, membranes, robots, dds, foxglove) ships here
        # too. repo_config is a link to ../../config: a source path with '..' would make
        # colcon's --symlink-install write outside its build directory.
    ] + _tree('config', 'config') + _tree('repo_config', 'config'),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='gr-robot developers',
    maintainer_email='gr-robot@example.org',
    description=(
        'Differential-drive controller enforcing a.v = 0 with k(r) and v(r) tables, '
        'bringup of the control graph, and MCAP recording and analysis.'
    ),
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'controller = gr_robot_control.nodes.controller:main',
            'recorder = gr_robot_control.nodes.recorder:main',
            'foxglove_server = gr_robot_control.nodes.foxglove_server:main',
            'prediction_markers = gr_robot_control.nodes.prediction_markers:main',
            'gr-bringup = gr_robot_control.cli.bringup:main',
            'gr-bag = gr_robot_control.cli.bag:main',
            'gr-analyze = gr_robot_control.cli.analyze:main',
            'gr-demo = gr_robot_control.cli.demo:main',
            'vehicle_link = gr_robot_control.nodes.vehicle_link:main',
            'gr-vehicle-emulator = gr_robot_control.cli.vehicle_emulator:main',
            'gr-estop = gr_robot_control.cli.estop:main',
        ],
    },
)
