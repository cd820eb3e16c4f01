"""uwr_identify on bags of the ROS closed loop: known plants back (lockstep and realtime), and
the identified params file loaded by the real controller node and by closed_loop (eq. 29's
bounds: test_identification.py, on the same samples the loop records: lockstep equals the
offline run to the last bit)."""

import json
import subprocess

from conftest import REPO, console_script
import pytest
from ros_helpers import run_closed_loop
from test_identification import HEAVY, LIGHT, truth
import yaml

from uwr_bag.identify import load_samples
from uwr_bag.identify import main as identify_main
from uwr_control.control_loop import controller_from_values
from uwr_control.trajectory import CosinePath
from uwr_sim.closed_loop import PlantConfig
from uwr_sim.commissioning import IDENTIFICATION_NOISE
from uwr_sim.identification_study import recorded_run

# one pytest-xdist worker runs the module: its loops are run once
pytestmark = [pytest.mark.ros, pytest.mark.xdist_group('ros_identify')]

CONFIG = f'{REPO}/config/uwr.yaml'
NOISE = IDENTIFICATION_NOISE
EXCITATION_S = '20.3'  # one sweep: cycles of 10, 6.3 and 4 s


def plant_file(folder, **values) -> str:
    """A params file giving uwr_sim_node the plant."""
    path = folder / 'plant.yaml'
    path.write_text(yaml.safe_dump({'/**/uwr_sim_node': {'ros__parameters': values}}))
    return str(path)


def identify(bag, *arguments):
    """uwr_identify --json on the bag: (process, document or None)."""
    done = subprocess.run([console_script('uwr_identify'), bag, '--json', *arguments],
                          capture_output=True, text=True, timeout=120)
    return done, (json.loads(done.stdout) if done.returncode == 0 else None)


def identify_here(capsys, bag, *arguments) -> dict:
    """uwr_identify --json run in this process (the console script is run above)."""
    assert identify_main([bag, '--json', *arguments]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def recorded_loop(folder, plant: dict, *arguments):
    """A lockstep RNPC loop on the plant, recorded: (metrics, bag)."""
    done, metrics, out = run_closed_loop(folder, '--params', CONFIG, '--params',
                                         plant_file(folder, **plant), *arguments)
    assert done.returncode == 0, done.stderr
    return metrics, json.loads((out / 'run.json').read_text())['bag']


def constant(config) -> dict:
    return {'scenario': 'constant', 'mass_kg': config.mass_kg,
            'drag_coefficient': config.drag_coefficient,
            'thrust_forward': config.thrust_forward, 'thrust_backward': config.thrust_backward,
            'thruster_tau': config.thruster_tau, **NOISE}


@pytest.fixture(scope='module')
def heavy_cosine(tmp_path_factory):
    """The heavy plant under the default model over one period of the paper's cosine path."""
    return recorded_loop(tmp_path_factory.mktemp('heavy'), constant(HEAVY), '--duration',
                         '10')


@pytest.fixture(scope='module')
def light_excitation(tmp_path_factory):
    """The light plant on one sweep of the excitation path."""
    return recorded_loop(tmp_path_factory.mktemp('light'), constant(LIGHT), '--path',
                         'excitation', '--duration', EXCITATION_S)


def test_the_loop_records_the_offline_runs_samples_and_metrics(heavy_cosine):
    """The docs' lockstep commissioning figures are computed offline: the bag's samples and
    the launcher's metrics equal the offline run's to the last bit."""
    metrics, bag = heavy_cosine
    samples, offline = recorded_run(PlantConfig(**constant(HEAVY)), CosinePath(), 10.0,
                                    controller_from_values({}), 0.01)
    recorded = load_samples(bag)
    for column in ('t', 'x', 'xdot', 'omega', 'omega_ref'):
        assert getattr(recorded, column).tolist() == getattr(samples, column).tolist(), column
    assert metrics == offline


def _within(estimate, value, tolerance, name):
    assert estimate[name] == pytest.approx(value, rel=tolerance), name
    low, high = estimate[name + '_ci95']
    assert low <= value <= high, (name, low, value, high)


@pytest.mark.parametrize('run', ['heavy_cosine', 'light_excitation'])
def test_a_known_plant_comes_back_from_its_bag(request, capsys, run):
    """C_D and both C_T within 5 % given M, T_v within 15 %, the ratios within 5 % without
    M; every 95 % interval holds the truth."""
    plant = HEAVY if run == 'heavy_cosine' else LIGHT
    _, bag = request.getfixturevalue(run)
    done, ratios = identify(bag)
    assert done.returncode == 0, done.stderr
    assert ratios['mass_kg'] is None and ratios['mass_kg_ci95'] is None
    for name, value in truth(plant).items():
        _within(ratios, value, 0.15 if name == 'thruster_tau' else 0.05, name)
    absolute = identify_here(capsys, bag, '--mass-kg', str(plant.mass_kg))
    for name, value in (('drag_coefficient', plant.drag_coefficient),
                        ('thrust_forward', plant.thrust_forward),
                        ('thrust_backward', plant.thrust_backward)):
        _within(absolute, value, 0.05, name)
    from_thrust = identify_here(capsys, bag, '--thrust-forward', str(plant.thrust_forward))
    _within(from_thrust, plant.mass_kg, 0.05, 'mass_kg')


@pytest.mark.realtime
def test_a_realtime_run_identifies_as_well(tmp_path, capsys):
    """The real robot runs in realtime: steps of jittering length, commands applied a little
    after their state. The heavy plant over the first cycle of the excitation path (10 s)."""
    _, bag = recorded_loop(tmp_path, constant(HEAVY), '--mode', 'realtime', '--path',
                           'excitation', '--duration', '10')
    # late ticks (a stalled host) are steps of several periods with the command held: they
    # are identified as they come, never a reason to refuse the bag
    assert identify_main([bag, '--json', '--mass-kg', str(HEAVY.mass_kg)]) == 0, \
        capsys.readouterr().err
    document = json.loads(capsys.readouterr().out)
    for name, value in (('drag_coefficient', HEAVY.drag_coefficient),
                        ('thrust_forward', HEAVY.thrust_forward),
                        ('thrust_backward', HEAVY.thrust_backward)):
        assert document[name] == pytest.approx(value, rel=0.05), name
    assert document['thruster_tau'] == pytest.approx(HEAVY.thruster_tau, rel=0.15)


def test_rnpc_with_the_identified_params_file_tracks_better(heavy_cosine, tmp_path, ros):
    """The recipe: identify from the loop's bag, load the file after config/uwr.yaml; the
    same plant and path track better than under the default model, and the real controller
    node loads the file with --params-file."""
    default_metrics, bag = heavy_cosine
    params = tmp_path / 'identified.yaml'
    done, _ = identify(bag, '--mass-kg', str(HEAVY.mass_kg), '--out', str(params))
    assert done.returncode == 0, done.stderr
    done, tuned, _ = run_closed_loop(tmp_path, '--params', CONFIG, '--params',
                                     plant_file(tmp_path, **constant(HEAVY)),
                                     '--params', str(params), '--no-record', '--duration',
                                     '10')
    assert done.returncode == 0, done.stderr
    # (its commands vary more: the heavier plant's true gain is lower, so the same state noise
    # asks for more thrust)
    assert tuned['rms_error_m'] < 0.7 * default_metrics['rms_error_m'], (tuned,
                                                                        default_metrics)
    assert tuned['max_abs_error_m'] < default_metrics['max_abs_error_m']

    from uwr_control.nodes.controller_node import ControllerNode
    node = ControllerNode(context=ros.context, cli_args=[
        '--ros-args', '--params-file', CONFIG, '--params-file', str(params)])
    try:
        written = yaml.safe_load(params.read_text())['/**/uwr_controller_node'][
            'ros__parameters']
        for name, value in written.items():
            assert node.get_parameter(name).value == value, name
    finally:
        node.destroy_node()
