"""ament_python build for smartbeam_ros (colcon / ros2 run, and pip for the venv)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'smartbeam_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml') + glob('config/*.json') + glob('config/*.xml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='smartbeam_ros maintainers',
    maintainer_email='maintainers@smartbeam-ros.example.com',
    description='Piezo smart beam vibration control (PSMC+AAC vs PD) as a ROS 2 graph',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'smartbeam = smartbeam_ros.cli:main',
            'plant_node = smartbeam_ros.nodes.plant_node:main',
            'controller_node = smartbeam_ros.nodes.controller_node:main',
            'disturbance_node = smartbeam_ros.nodes.disturbance_node:main',
            'recorder_node = smartbeam_ros.nodes.recorder_node:main',
            'replay_node = smartbeam_ros.nodes.replay_node:main',
            'live_node = smartbeam_ros.nodes.live_node:main',
        ],
    },
)
