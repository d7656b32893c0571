"""ament_python package: the same tree serves ``pip install -e .`` and ``colcon build``."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'teleop_ndob_ros'

# Every dependency is pinned here and only here: scripts/bootstrap installs `.[test]`.
INSTALL_REQUIRES = [
    'ros-jazzy-rclpy[fastrtps]==7.1.6',
    'ros-jazzy-common-interfaces==5.3.6',
    'numpy==2.4.6',
    'scipy==1.17.1',
    'PyYAML==6.0.4',
    'mcap==1.6.0',
    'mcap-ros2-support==0.6.0',
    'zstandard==0.26.0',
    'rosbags==0.11.9',
    'matplotlib==3.11.2',
    'pin==4.1.0',  # Pinocchio: rigid-body dynamics of URDF arms (core/urdf.py)
    'example-robot-data==6.0.0',  # URDFs of real robots: robot.example
    'threadpoolctl==3.8.0',  # one BLAS thread for the core's small matrices (core/blas.py)
    'numba==0.68.1',  # the URDF arms' RK4 stage kernels (core/stacked_rk4.py); llvmlite 0.50.0
    'foxglove-sdk==0.30.3',  # run --view: the Foxglove WebSocket server (view/server.py)
]
TEST_REQUIRES = [
    'pytest==9.2.0',
    'hypothesis==6.173.2',
    'ruff==0.17.7',
    'mypy==2.4.1',
    'types-PyYAML',
    'colcon-common-extensions==0.3.0',
]

NODES = ['human_force', 'master_sim', 'slave_sim', 'ndob', 'ttc', 'link', 'recorder', 'viewer']

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/urdf', glob('config/urdf/*.urdf')),
        ('share/' + package_name + '/config/foxglove', glob('config/foxglove/*.json')),
    ],
    install_requires=INSTALL_REQUIRES,
    extras_require={'test': TEST_REQUIRES},
    zip_safe=True,
    maintainer='teleop_ndob_ros maintainers',
    maintainer_email='maintainers@teleop-ndob-ros.invalid',
    description='NDOB + TTC tele-operation rig for ROS 2 Jazzy (Lichiardopol et al.)',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [
            'teleop-ndob = teleop_ndob_ros.cli:main',
            'teleop-ndob-example-driver = teleop_ndob_ros.drivers.example_driver:main',
            *[f'{n} = teleop_ndob_ros.nodes.{n}:main' for n in NODES],
        ],
    },
)
