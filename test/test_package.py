"""uwr is a correct ROS 2 package: package.xml, colcon build layout, no rclpy in pure code."""

import ast
import os
import subprocess

from catkin_pkg.package import parse_package
from conftest import REPO, console_script

PURE_PACKAGES = ('uwr_control', 'uwr_sim', 'uwr_msgs_json')


def test_package_xml_parses_with_catkin_pkg():
    package = parse_package(os.path.join(REPO, 'package.xml'))
    assert package.name == 'uwr'
    assert package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    depends = {dependency.name for dependency in package.exec_depends}
    assert {'rclpy', 'std_msgs', 'nav_msgs', 'sensor_msgs', 'trajectory_msgs',
            'diagnostic_msgs', 'rosgraph_msgs', 'python3-numpy'} <= depends


def test_setup_py_never_requires_rclpy():
    source = open(os.path.join(REPO, 'setup.py')).read()
    assert 'rclpy' not in source.split('install_requires')[1].split(']')[0]


def _imports(path):
    tree = ast.parse(open(path).read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


def test_pure_logic_never_imports_rclpy():
    for package in PURE_PACKAGES:
        for folder, _, files in os.walk(os.path.join(REPO, package)):
            for name in files:
                is_ros_side = name.endswith('_node.py') or name.startswith('ros_')
                if name.endswith('.py') and not is_ros_side:
                    path = os.path.join(folder, name)
                    modules = set(_imports(path))
                    assert not any(m.split('.')[0] == 'rclpy' for m in modules), path


def declared_console_scripts():
    """The CONSOLE_SCRIPTS list of setup.py, read without running setup()."""
    tree = ast.parse(open(os.path.join(REPO, 'setup.py')).read())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == 'CONSOLE_SCRIPTS':
            return ast.literal_eval(node.value)
    raise AssertionError('setup.py has no CONSOLE_SCRIPTS')


def test_colcon_build_installs_every_executable_under_lib_uwr(tmp_path):
    colcon = console_script('colcon')
    subprocess.run([colcon, '--log-base', str(tmp_path / 'log'), 'build', '--base-paths', REPO,
                    '--build-base', str(tmp_path / 'build'),
                    '--install-base', str(tmp_path / 'install')],
                   check=True, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    prefix = tmp_path / 'install' / 'uwr'
    assert (prefix / 'share' / 'uwr' / 'package.xml').is_file()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'uwr').is_file()
    executables = sorted(line.split('=')[0].strip() for line in declared_console_scripts())
    installed = sorted(os.listdir(prefix / 'lib' / 'uwr'))
    assert installed == executables
    site = next((prefix / 'lib').glob('python3*/site-packages'))
    done = subprocess.run([str(prefix / 'lib' / 'uwr' / 'uwr_experiment'), '--json',
                           '--duration', '0.5'], capture_output=True, text=True, timeout=60,
                          env={**os.environ, 'PYTHONPATH': str(site)}, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert '"steps": 50' in done.stdout
