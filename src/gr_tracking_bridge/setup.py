from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'gr_tracking_bridge'


def _tree(src, dest):
    """(install dir, files) pairs for every file below src, installed below share/<pkg>/dest."""
    pairs = []
    for root, _dirs, files in os.walk(src):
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
        'OptiTrack NatNet pose bridge, mocap state estimation and tilt-IMU filtering of '
        'membrane radius and heading.'
    ),
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'natnet_bridge = gr_tracking_bridge.nodes.natnet_bridge:main',
            'state = gr_tracking_bridge.nodes.state:main',
            'tilt_filter = gr_tracking_bridge.nodes.tilt_filter:main',
            'natnet_emulator = gr_tracking_bridge.nodes.natnet_emulator:main',
            'gr-natnet = gr_tracking_bridge.cli.natnet:main',
            'gr-calibrate = gr_tracking_bridge.cli.calibrate:main',
        ],
    },
)
