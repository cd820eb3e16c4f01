"""uwr is a correct ROS 2 package: package.xml, colcon build layout, rosdep keys, and its
packages layered: the contract at the bottom, no cycles, ROS only at the edges."""

import ast
import json
import os
import subprocess

from catkin_pkg.package import parse_package
from conftest import REPO, console_script
import domains
import pytest


def test_package_xml_parses_with_catkin_pkg():
    package = parse_package(os.path.join(REPO, 'package.xml'))
    assert package.name == 'uwr'
    assert package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    depends = {dependency.name for dependency in package.exec_depends}
    assert {'rclpy', 'std_msgs', 'nav_msgs', 'sensor_msgs', 'trajectory_msgs',
            'diagnostic_msgs', 'rosgraph_msgs', 'python3-numpy'} <= depends


def test_the_license_file_package_xml_names_and_a_changelog_of_this_version():
    from catkin_pkg.changelog import get_changelog_from_path
    package = parse_package(os.path.join(REPO, 'package.xml'))
    [license_] = package.licenses
    assert str(license_) == 'Apache-2.0' and license_.file == 'LICENSE'
    with open(os.path.join(REPO, license_.file)) as stream:
        assert 'Apache License' in stream.read(300)
    changelog = get_changelog_from_path(os.path.join(REPO, 'CHANGELOG.rst'), 'uwr')
    versions = [version for version, _, _ in changelog.foreach_version()]
    newest = max(versions, key=lambda text: tuple(int(part) for part in text.split('.')))
    assert newest == package.version  # the newest entry is this version
    setup_source = open(os.path.join(REPO, 'setup.py')).read()
    assert f"version='{package.version}'" in setup_source


def test_setup_py_never_requires_rclpy():
    source = open(os.path.join(REPO, 'setup.py')).read()
    assert 'rclpy' not in source.split('install_requires')[1].split(']')[0]


def _imports(path):
    """Every module path imports (absolute imports, at any depth of the file)."""
    tree = ast.parse(open(path).read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


#: Our packages from the bottom up: each imports only those below it.
LAYERS = ('uwr_msgs_json', 'uwr_control', 'uwr_bag', 'uwr_sim')
#: The subpackages where ROS lives; nothing outside them imports ROS or them.
ROS_SUBPACKAGES = ('nodes', 'ros', 'launch')


def layering_violations(root: str) -> list:
    """What breaks the layering rules in the source tree at root, one line each."""
    from uwr_msgs_json.dependencies import ROS_MODULES
    found = []
    for layer, package in enumerate(LAYERS):
        for folder, _, files in os.walk(os.path.join(root, package)):
            relative = os.path.relpath(folder, root).split(os.sep)
            ros_side = len(relative) > 1 and relative[1] in ROS_SUBPACKAGES
            for name in sorted(files):
                if not name.endswith('.py'):
                    continue
                path = os.path.join(folder, name)
                where = os.path.relpath(path, root)
                for module in _imports(path):
                    parts = module.split('.')
                    if parts[0] in LAYERS and LAYERS.index(parts[0]) > layer:
                        found.append(f'{where}: {package} imports {module}, a layer above')
                    if ros_side:
                        continue
                    if parts[0] in ROS_MODULES:
                        found.append(f'{where}: imports {module} outside nodes/ros/launch')
                    if parts[0] in LAYERS and len(parts) > 1 and parts[1] in ROS_SUBPACKAGES:
                        found.append(f'{where}: imports {module} (ROS) from pure code')
    return found


def test_packages_are_layered_and_ros_stays_in_nodes_ros_and_launch():
    assert layering_violations(REPO) == []


def test_the_plant_side_loads_no_control_law():
    """The sim node, the bridge and the emulator build their plant from uwr_sim.plant_config:
    importing them loads no controller module (the sim node's import 306 -> 184 ms)."""
    import sys
    probe = ('import sys\n'
             'import uwr_sim.nodes.sim_node, uwr_sim.nodes.station_bridge_node\n'
             'import uwr_sim.station_emulator\n'
             'print(sorted(n for n in sys.modules if n.startswith("uwr_control") or '
             'n == "casadi"))\n')
    done = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                          timeout=60, check=True, cwd=REPO)
    assert done.stdout.strip() == "['uwr_control', 'uwr_control.metrics']"


def test_the_layering_check_finds_each_kind_of_violation(tmp_path):
    for package in LAYERS:
        (tmp_path / package / 'nodes').mkdir(parents=True)
    (tmp_path / 'uwr_msgs_json' / 'up.py').write_text('def f():\n    import uwr_sim.plant\n')
    (tmp_path / 'uwr_control' / 'law.py').write_text('from nav_msgs.msg import Odometry\n')
    (tmp_path / 'uwr_bag' / 'pure.py').write_text('from uwr_msgs_json.ros import support\n')
    (tmp_path / 'uwr_sim' / 'nodes' / 'ok.py').write_text('import rclpy\nimport uwr_bag.nodes\n')
    assert layering_violations(str(tmp_path)) == [
        'uwr_msgs_json/up.py: uwr_msgs_json imports uwr_sim.plant, a layer above',
        'uwr_control/law.py: imports nav_msgs.msg outside nodes/ros/launch',
        'uwr_bag/pure.py: imports uwr_msgs_json.ros (ROS) from pure code']


OUR_PACKAGES = ('uwr_control', 'uwr_sim', 'uwr_msgs_json', 'uwr_bag')


def test_every_import_has_a_rosdep_key_or_says_what_to_install():
    """package.xml declares each third-party module with a rosdep key; the pip-only ones
    are in requirements.txt and named by missing_module_message (package.xml's rule)."""
    import sys

    from uwr_msgs_json.dependencies import PIP_ONLY, ROSDEP_KEYS
    package = parse_package(os.path.join(REPO, 'package.xml'))
    declared = {dependency.name for dependency in package.exec_depends}
    assert set(ROSDEP_KEYS.values()) == declared  # no key missing, none left over
    with open(os.path.join(REPO, 'requirements.txt')) as stream:
        pinned = {line.split('==')[0].strip().lower() for line in stream
                  if '==' in line and not line.startswith('#')}
    assert set(PIP_ONLY.values()) <= pinned
    third_party = set()
    for package_dir in OUR_PACKAGES:
        for folder, _, files in os.walk(os.path.join(REPO, package_dir)):
            for name in (n for n in files if n.endswith('.py')):
                for module in _imports(os.path.join(folder, name)):
                    top = module.split('.')[0]
                    if top not in sys.stdlib_module_names and top not in OUR_PACKAGES:
                        third_party.add(top)
    assert third_party <= set(ROSDEP_KEYS) | set(PIP_ONLY), third_party - set(ROSDEP_KEYS)
    assert {'rclpy', 'mcap', 'rosbags', 'casadi', 'ament_index_python'} <= third_party


def test_a_venv_made_with_python_m_venv_gets_a_setuptools_that_builds_the_editable_install():
    """`python3 -m venv .venv` brings ensurepip's setuptools (65.5 on 3.11), without
    bdist_wheel: requirements.txt pins one that has it (70.1 on), so setup_venv's install
    upgrades a reused venv's before the editable install (no build isolation) needs it."""
    with open(os.path.join(REPO, 'requirements.txt')) as stream:
        pins = dict(line.split('#')[0].strip().split('==') for line in stream
                    if '==' in line.split('#')[0] and ';' not in line)
    version = tuple(int(part) for part in pins['setuptools'].split('.')[:2])
    assert version >= (70, 1), pins['setuptools']


@pytest.mark.parametrize('program,module', [('uwr_bag', 'mcap'), ('uwr_analyze', 'rosbags'),
                                            ('uwr_sim_node', 'rclpy'),
                                            ('uwr_foxglove', 'foxglove')])
def test_a_missing_module_is_one_line_naming_what_to_install(tmp_path, program, module):
    """The console script run with module hidden (as on an install without it)."""
    hider = tmp_path / 'sitecustomize.py'
    hider.write_text(f'import sys\nsys.modules[{module!r}] = None\n')
    done = subprocess.run([console_script(program), '--help'], capture_output=True, text=True,
                          timeout=60, env={**os.environ, 'PYTHONPATH': os.pathsep.join(
                              filter(None, [str(tmp_path), os.environ.get('PYTHONPATH')]))})
    assert done.returncode == 2 and 'Traceback' not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f'needs the Python module {module!r}' in lines[0], lines
    assert ('pip install' in lines[0]) and (module not in ('mcap', 'foxglove')
                                            or 'no rosdep key' in lines[0])


def declared_console_scripts():
    """The CONSOLE_SCRIPTS list of setup.py, read without running setup()."""
    tree = ast.parse(open(os.path.join(REPO, 'setup.py')).read())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == 'CONSOLE_SCRIPTS':
            return ast.literal_eval(node.value)
    raise AssertionError('setup.py has no CONSOLE_SCRIPTS')


@pytest.mark.slow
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
    assert not (prefix / 'share' / 'uwr' / 'launch_scripts').exists()  # venv helpers only
    # ros2 run uwr uwr_closed_loop: the launcher in lib/uwr starts its sibling executables,
    # found from there (not from a venv on PATH or beside the interpreter)
    env = {key: value for key, value in os.environ.items() if key != 'VIRTUAL_ENV'}
    env.update(PYTHONPATH=str(site), PATH='/usr/bin:/bin', ROS_DOMAIN_ID=str(domains.reserve()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               AMENT_PREFIX_PATH=str(prefix))  # what sourcing install/setup.bash sets
    out = tmp_path / 'run'
    ran = subprocess.run([str(prefix / 'lib' / 'uwr' / 'uwr_closed_loop'), '--duration', '0.2',
                          '--out', str(out), '--quiet', '--no-record'], capture_output=True,
                         text=True, timeout=240, env=env, cwd=tmp_path)
    assert ran.returncode == 0, ran.stderr
    started = json.loads((out / 'run.json').read_text())['executables']
    assert sorted(started) == ['uwr_controller_node', 'uwr_sim_node', 'uwr_trajectory_node']
    assert all(path == str(prefix / 'lib' / 'uwr' / name) for name, path in started.items())
    # colcon test takes pytest (extras_require test) and colcon test-result counts its tests
    results = tmp_path / 'test_results'
    tested = subprocess.run([colcon, '--log-base', str(tmp_path / 'log'), 'test',
                             '--base-paths', REPO, '--build-base', str(tmp_path / 'build'),
                             '--install-base', str(tmp_path / 'install'),
                             '--test-result-base', str(results), '--pytest-args', '-k',
                             'percentiles or test_fuzz', '-p', 'no:xdist'],
                            capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert tested.returncode == 0, tested.stdout + tested.stderr
    summary = subprocess.run([console_script('colcon'), 'test-result', '--test-result-base',
                              str(results), '--all'], capture_output=True, text=True,
                             timeout=60, cwd=tmp_path)
    assert 'pytest.xml' in summary.stdout, summary.stdout
    counts = summary.stdout.strip().splitlines()[-1]
    assert counts.startswith('Summary: ') and ' 0 errors, 0 failures' in counts, counts
    assert int(counts.split()[1]) >= 3, counts  # pytest ran them, not unittest's 0
