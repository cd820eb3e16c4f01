"""What each third-party import of uwr needs on a ROS 2 install, once (no rclpy here).

package.xml declares every module that has a rosdep key; the others come from pip
(requirements.txt). A missing one ends a program with one line naming what to install.
"""

from typing import Dict, Optional

__all__ = ['ROSDEP_KEYS', 'PIP_ONLY', 'ROS_MODULES', 'missing_module_message', 'pyplot']

#: Imported module -> the rosdep key package.xml declares for it.
ROSDEP_KEYS: Dict[str, str] = {
    'rclpy': 'rclpy', 'ament_index_python': 'ament_index_python',
    'builtin_interfaces': 'builtin_interfaces', 'std_msgs': 'std_msgs',
    'geometry_msgs': 'geometry_msgs',
    'nav_msgs': 'nav_msgs', 'sensor_msgs': 'sensor_msgs',
    'trajectory_msgs': 'trajectory_msgs', 'diagnostic_msgs': 'diagnostic_msgs',
    'rosgraph_msgs': 'rosgraph_msgs', 'rcl_interfaces': 'rcl_interfaces',
    'lifecycle_msgs': 'lifecycle_msgs',
    'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
    'casadi': 'casadi-pip',
}
#: The ROS 2 modules among them: only nodes/, ros/ and launch/ subpackages import these.
ROS_MODULES = frozenset(ROSDEP_KEYS) - {'numpy', 'yaml', 'matplotlib', 'casadi'}
#: Imported module -> its pip requirement, for modules rosdep has no key for.
PIP_ONLY: Dict[str, str] = {'mcap': 'mcap', 'rosbags': 'rosbags', 'zstandard': 'zstandard',
                            'lz4': 'lz4', 'foxglove': 'foxglove-sdk',
                            'dask': 'dask', 'distributed': 'distributed'}


def missing_module_message(name: Optional[str]) -> str:
    """One line saying how to install the missing module name."""
    top = (name or '?').split('.')[0]
    if top in PIP_ONLY:
        how = (f'pip install {PIP_ONLY[top]} (no rosdep key; the pinned version is in '
               'requirements.txt)')
    elif top in ROSDEP_KEYS:
        how = (f'rosdep install --from-paths src --ignore-src (key {ROSDEP_KEYS[top]}), or '
               'pip install -r requirements.txt')
    else:
        how = 'pip install -r requirements.txt'
    return f'needs the Python module {top!r}, which is not installed: {how}'


def pyplot():
    """matplotlib.pyplot drawing to files (the Agg backend: no display needed)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt
