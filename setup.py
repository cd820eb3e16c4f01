"""ament_python build of the uwr package; rclpy comes from ROS or requirements.txt."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'uwr'

CONSOLE_SCRIPTS = [
    'uwr_experiment = uwr_msgs_json.early_signals:experiment',
    'uwr_reproduce_paper = uwr_msgs_json.early_signals:reproduce_paper',
    'uwr_sim_node = uwr_msgs_json.early_signals:sim_node',
    'uwr_trajectory_node = uwr_msgs_json.early_signals:trajectory_node',
    'uwr_controller_node = uwr_msgs_json.early_signals:controller_node',
    'uwr_closed_loop = uwr_msgs_json.early_signals:closed_loop',
    'uwr_recorder = uwr_msgs_json.early_signals:recorder',
    'uwr_player = uwr_msgs_json.early_signals:player',
    'uwr_analyze = uwr_msgs_json.early_signals:analyze',
    'uwr_regress = uwr_msgs_json.early_signals:regress',
    'uwr_identify = uwr_msgs_json.early_signals:identify',
    'uwr_bag = uwr_msgs_json.early_signals:bag',
    'uwr_station_emulator = uwr_msgs_json.early_signals:station_emulator',
    'uwr_station_bridge = uwr_msgs_json.early_signals:station_bridge',
    'uwr_fault_relay = uwr_msgs_json.early_signals:fault_relay',
    'uwr_lifecycle = uwr_msgs_json.early_signals:lifecycle',
    'uwr_estop = uwr_msgs_json.early_signals:estop',
    'uwr_foxglove = uwr_msgs_json.early_signals:foxglove',
]

setup(
    name=PACKAGE,
    version='0.6.0',
    packages=find_packages(include=['uwr_control', 'uwr_control.*', 'uwr_sim', 'uwr_sim.*',
                                    'uwr_msgs_json', 'uwr_msgs_json.*', 'uwr_bag', 'uwr_bag.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml', 'LICENSE', 'CHANGELOG.rst']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/config/foxglove', glob('config/foxglove/*.json')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy'],
    extras_require={'test': ['pytest']},  # colcon test runs pytest (colcon-core's rule)
    zip_safe=True,
    maintainer='uwr developers',
    maintainer_email='uwr@example.org',
    description='UWR simulator and robust nonlinear predictive control on ROS 2 Jazzy',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
