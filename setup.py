"""Build script for the spine_control ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'spine_control'

# Executables, as `ros2 run spine_control <name>` finds them in lib/spine_control.
CONSOLE_SCRIPTS = [
    'trajectory_generator = spine_control.nodes.trajectory_generator:main',
    'joint_controller = spine_control.nodes.joint_controller:main',
    'current_allocator = spine_control.nodes.current_allocator:main',
    'sim_plant = spine_sim.sim_plant_node:main',
    'mcu_emulator = spine_hw_bridge.mcu_emulator:main',
    'hw_bridge = spine_hw_bridge.hw_bridge_node:main',
    'bag_recorder = spine_control.nodes.bag_recorder:main',
    'robot_description = spine_control.nodes.robot_description:main',
    'spine_viewer = spine_control.nodes.spine_viewer:main',
    'spine_bringup = spine_control.launch.bringup:main',
    'spine_demo = spine_control.experiment.cli:main',
    'spine_analyze = spine_control.analysis.analyze:main',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['spine_control*', 'spine_sim*', 'spine_hw_bridge*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.*'))),
        ('share/' + PACKAGE + '/urdf', sorted(glob('urdf/*'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='spine_control maintainers',
    maintainer_email='spine-control@example.org',
    description='ROS 2 control stack for the Ku and Banerjee electromechanical spine.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
