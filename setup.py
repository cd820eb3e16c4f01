"""ament_python build of the uwr package; rclpy comes from ROS or requirements.txt."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'uwr'

CONSOLE_SCRIPTS = [
    'uwr_experiment = uwr_sim.experiment:main',
    'uwr_reproduce_paper = uwr_sim.study:main',
    'uwr_sim_node = uwr_sim.sim_node:main',
    'uwr_trajectory_node = uwr_control.trajectory_node:main',
    'uwr_controller_node = uwr_control.controller_node:main',
    'uwr_closed_loop = uwr_sim.ros_closed_loop:main',
    'uwr_recorder = uwr_bag.recorder_node:main',
    'uwr_player = uwr_bag.player_node:main',
    'uwr_analyze = uwr_bag.analyze:main',
    'uwr_regress = uwr_bag.regress:main',
    'uwr_bag = uwr_bag.cli:main',
    'uwr_station_emulator = uwr_sim.station_emulator:main',
    'uwr_station_bridge = uwr_sim.station_bridge_node:main',
    'uwr_fault_relay = uwr_sim.fault_relay_node:main',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['uwr_control', 'uwr_control.*', 'uwr_sim', 'uwr_sim.*',
                                    'uwr_msgs_json', 'uwr_msgs_json.*', 'uwr_bag', 'uwr_bag.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch_scripts', glob('launch_scripts/*')),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='uwr developers',
    maintainer_email='uwr@example.org',
    description='UWR simulator and robust nonlinear predictive control on ROS 2 Jazzy',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
