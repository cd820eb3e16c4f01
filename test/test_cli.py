"""uwr_experiment and uwr_reproduce_paper as a user runs them."""

import csv
import json
import os
import subprocess
import sys

from conftest import REPO, console_script
import pytest

from uwr_control.metrics import METRIC_KEYS
from uwr_msgs_json.contract import TRACE_COLUMNS
from uwr_sim.experiment import main


def test_json_metrics_on_stdout(capsys):
    assert main(['--json', '--controller', 'smc', '--duration', '5']) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics['steps'] == 500


def test_trace_and_plot(tmp_path, capsys):
    trace, plot = tmp_path / 'run.csv', tmp_path / 'run.png'
    assert main(['--duration', '2', '--control-period', '0.005', '--trace', str(trace),
                 '--plot', str(plot), '--scenario', 'nominal', '--thruster-model',
                 'torque']) == 0
    with open(trace) as stream:
        rows = list(csv.reader(stream))
    assert tuple(rows[0]) == TRACE_COLUMNS
    assert len(rows) == 1 + 400
    assert float(rows[2][0]) == pytest.approx(0.005)
    assert plot.read_bytes()[:4] == b'\x89PNG'
    assert 'rms' in capsys.readouterr().out


@pytest.mark.parametrize('argv, message', [
    (['--h', '0'], 'h must be within'),
    (['--s-lim', '-1'], 's_lim must be within'),
    (['--mass-min', '200'], 'mass_min must be < mass_max'),
    (['--duration', '0.015'], 'duration must be a whole number of control periods'),
    (['--thruster-tau', 'nan'], 'thruster_tau must be finite'),
])
def test_bad_values_give_one_line_and_exit_code_2(argv, message, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('uwr_experiment: error: ')
    assert message in lines[0]
    assert captured.out == ''


def test_unknown_choice_exits_2(capsys):
    with pytest.raises(SystemExit) as raised:
        main(['--controller', 'lqr'])
    assert raised.value.code == 2
    with pytest.raises(SystemExit):
        main(['--scenario', 'ocean'])


def test_unwritable_trace_is_refused_before_running(tmp_path, capsys):
    target = tmp_path / 'missing' / 'run.csv'
    assert main(['--trace', str(target)]) == 2
    assert 'does not exist' in capsys.readouterr().err
    assert not target.parent.exists()


@pytest.mark.slow
def test_installed_console_scripts_run(tmp_path):
    done = subprocess.run([console_script('uwr_experiment'), '--json', '--duration', '1'],
                          capture_output=True, text=True, timeout=60, check=True)
    assert json.loads(done.stdout)['steps'] == 100
    failed = subprocess.run([console_script('uwr_experiment'), '--h', '-1'],
                            capture_output=True, text=True, timeout=60)
    assert failed.returncode == 2 and 'Traceback' not in failed.stderr
    study = subprocess.run([console_script('uwr_reproduce_paper'), '--out', str(tmp_path),
                            '--no-plots', '--duration', '2', '--monte-carlo', '20',
                            '--nmpc-runs', '1', '--sweep-runs', '5', '--identification-runs',
                            '2'],
                           capture_output=True, text=True, timeout=120, check=True)
    assert '| RNPC paper bound, eq. 29 (Fig. 7) |' in study.stdout


def test_a_node_loads_every_module_from_bytecode():
    """What a node imports (its module, rclpy, and rosidl_generator_py at its first publisher,
    which imports empy's em: the copy beside the console scripts, first on their sys.path)
    comes from bytecode setup_venv wrote, not compiled again at every start (65-100 ms of
    CPU for em.py alone). The test compiles first as setup_venv does (scripts/compile_bytecode):
    an edit since the set-up is compiled again, as setup_venv would."""
    subprocess.run([os.path.join(REPO, 'scripts', 'compile_bytecode'), sys.executable],
                   check=True, timeout=120)
    probe = (
        'import importlib._bootstrap_external as external, sys\n'
        f'sys.path.insert(0, {os.path.dirname(sys.executable)!r})\n'
        'compiled = []\n'
        'original = external.SourceLoader.source_to_code\n'
        'def source_to_code(self, data, path, *args, **kwargs):\n'
        '    compiled.append(path)\n'
        '    return original(self, data, path, *args, **kwargs)\n'
        'external.SourceLoader.source_to_code = source_to_code\n'
        'import uwr_control.nodes.controller_node, uwr_control.nodes.trajectory_node\n'
        'import uwr_sim.nodes.sim_node, uwr_bag.nodes.recorder_node, uwr_sim.launch.launcher\n'
        'from rosidl_generator_py import import_type_support\n'
        'import em\n'
        'print(em.__file__)\n'
        'print(compiled)\n')
    done = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                          timeout=60, env={**os.environ, 'PYTHONDONTWRITEBYTECODE': '1'})
    assert done.returncode == 0, done.stderr
    em_file, compiled = done.stdout.splitlines()
    assert os.path.dirname(em_file) == os.path.dirname(sys.executable)
    assert compiled == '[]', compiled


@pytest.mark.parametrize('module', ['uwr_sim.launch.launcher', 'uwr_sim.experiment',
                                    'uwr_bag.identify', 'uwr_sim.station_emulator'])
def test_help_shows_the_defaults_an_option_has_and_no_empty_ones(module):
    """`(default: None)`, `(default: )` and a flag's `(default: False)` are noise; a real
    default (a number, a path) is shown."""
    import importlib
    text = ' '.join(importlib.import_module(module).build_parser().format_help().split())
    for empty in ('(default: None)', '(default: )', '(default: False)'):
        assert empty not in text, (module, empty)
    assert '(default: ' in text


def test_a_closed_pipe_ends_a_program_quietly():
    """Every program's output through run_cli, cut by `| head`: exit 0, no Broken pipe
    (a program writing 10 MB into a pipe whose reader took 10 bytes)."""
    program = ('import sys; from uwr_msgs_json.cli import run_cli; '
               "sys.exit(run_cli('p', lambda: [print('x' * 999) for _ in range(10_000)] and 0))")
    done = subprocess.run(['bash', '-o', 'pipefail', '-c',
                           f'{sys.executable} -c "{program}" | head -c 10 > /dev/null'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stderr == '', done.stderr


def test_the_excitation_path_runs_offline_as_the_trajectory_node_publishes_it(tmp_path,
                                                                              capsys):
    """`uwr_experiment --path excitation` (the identification run, rehearsed offline)
    follows the path the node's SweepSettings make, and its options are refused as the
    node refuses them."""
    from uwr_control.trajectory import CosinePath, ExcitationPath
    trace = tmp_path / 'excitation.csv'
    assert main(['--path', 'excitation', '--fastest-period', '5', '--sweep-cycles', '2',
                 '--duration', '20', '--trace', str(trace)]) == 0
    path = ExcitationPath(CosinePath(), 5.0, 2)
    with open(trace) as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 2000
    assert [float(row['x_d']) for row in rows] == [path.sample(float(row['t'])).x_d
                                                   for row in rows]
    assert [float(row['t']) for row in rows[:3]] == [0.0, 0.01, 0.02]
    assert main(['--path', 'excitation', '--fastest-period', '50']) == 2
    assert 'fastest_period must be within (0, period = 10.0]' in capsys.readouterr().err
