"""benchmarks/run_all in its short version: every benchmark runs and prints every figure.

No timing checks: the figures are asserted to exist and to be consistent, and only ratios
measured in the same run are compared with bounds.
"""

import json
import os
import shutil
import subprocess
import sys

from conftest import REPO
import pytest

pytestmark = pytest.mark.ros


@pytest.mark.slow
def test_run_all_quick_measures_every_figure_and_renders_the_table(tmp_path):
    import domains
    first = domains.reserve(12)  # run_all takes twelve consecutive domain ids
    figures_file = tmp_path / 'figures.json'
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'run_all.py'),
                           '--quick', '--json', str(figures_file), '--domain-id', str(first)],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    figures = json.loads(figures_file.read_text())
    offline = figures['offline']
    assert set(offline['controllers']) == {'rnpc', 'npc', 'smc', 'pi', 'nmpc', 'rnpc_ct'}
    assert offline['nmpc_over_rnpc'] > 100.0
    assert offline['batch']['ratio_to_scalar_loop'] > 1.0
    ros = figures['ros']
    assert ros['ping_pong']['round_trips_per_s'] > 0.0 and ros['lockstep']['steps_per_s'] > 0
    at_100 = ros['realtime_100hz']
    assert at_100['latency_p99_s'] >= at_100['latency_p50_s'] > 0.0
    at_1k = ros['realtime_1khz']  # may overload the machine; then it says so
    assert 'failed' in at_1k or at_1k['latency_p99_s'] >= at_1k['latency_p50_s'] > 0.0
    stop = ros['estop']
    assert stop['stops'] == 20 and stop['latency_max_s'] >= stop['latency_p50_s'] > 0.0
    cases = ros['estop_cases']  # every publisher's stop, and the heaviest NMPC's
    assert [case['publisher'] for case in cases] == ['uwr_estop', 'ros2_topic_pub',
                                                     'best_effort', 'ros2_topic_pub']
    assert 'nmpc_steps:=200' in cases[-1]['controller']
    assert all(case['non_zero_after_stop'] == 0 for case in cases), cases
    trip = ros['watchdog']
    assert trip['trips'] == 5 and trip['non_zero_after_trip'] == 0, trip
    assert trip['latency_max_s'] >= trip['latency_p50_s'] >= trip['state_timeout_s'] * 0.5
    bag = figures['bag']
    slowest = bag['recorder']['tried'][0]
    assert slowest['lost'] == 0 and slowest['received'] == slowest['sent'] > 1000
    assert bag['decode']['ratio_analysis'] > 1.0 and bag['decode']['ratio_columnar'] > 3.0
    found = bag['identification']
    # two timings of different work (read + fit, and uwr_analyze's reader alone): typically
    # 1.4x apart, once 0.9x on a loaded CI machine, so no order between them is asserted
    assert found['samples'] == 2000 and found['identify_s'] > 0.0 and found['read_s'] > 0.0
    station = figures['station']
    assert station['lockstep']['metrics_equal']
    assert station['realtime_100hz']['station_latency_p50_s'] > 0.0
    watched = figures['foxglove']['100hz']
    assert watched['watched']['topics'] >= 6 and watched['watched']['received'] > 100
    assert watched['p99_ratio'] > 0.0
    tracking = figures['tracking']
    assert tracking['nmpc'] > 0.0 and tracking['rnpc'] > 0.0
    table = done.stdout
    assert table.count('\n| ') >= 15 and '| RNPC compute per control step |' in table
    assert '| e-stop: uwr_estop true → first zero command (20 stops' in table
    assert '| e-stop: best_effort true → first zero command (10 stops' in table
    assert '| watchdog: states stop → first zero command (5 trips' in table
    assert '| uwr_identify, 20 s 100 Hz bag: read + fit |' in table
    assert '| Foxglove: realtime 100 Hz state→command p99 with uwr_foxglove' in table
    readme = tmp_path / 'performance.md'
    shutil.copy(os.path.join(REPO, 'docs', 'performance.md'), readme)
    sys.path.insert(0, os.path.join(REPO, 'benchmarks'))
    try:
        import run_all
        run_all.write_table('new table', str(readme))
    finally:
        sys.path.pop(0)
    text = readme.read_text()
    assert f'{run_all.START}\nnew table\n{run_all.END}' in text


def test_a_benchmark_that_hangs_is_stopped_and_shows_where_it_was(tmp_path, monkeypatch):
    (tmp_path / 'stuck.py').write_text('import time\n\ndef wait_for_ever():\n'
                                       '    time.sleep(3600)\n\nwait_for_ever()\n')
    sys.path.insert(0, os.path.join(REPO, 'benchmarks'))
    try:
        import run_all
    finally:
        sys.path.pop(0)
    monkeypatch.setattr(run_all, 'HERE', str(tmp_path))
    monkeypatch.setitem(run_all.BUDGET_S, True, 2.0)
    with pytest.raises(RuntimeError, match='stuck.py did not end within 2 s') as raised:
        run_all._run('stuck.py', True)
    assert 'in wait_for_ever' in str(raised.value)  # the stack of the stuck process


@pytest.mark.parametrize('script', sorted(
    name for name in os.listdir(os.path.join(REPO, 'benchmarks'))
    if name.endswith('.py') and name != 'venv_guard.py'))
def test_a_benchmark_under_a_python_without_uwr_says_so_in_one_line(tmp_path, script):
    """Run by a Python that lacks uwr (here: without its site-packages), one line naming the
    interpreter to use and exit 2, not a ModuleNotFoundError traceback."""
    done = subprocess.run([sys.executable, '-S', '-E', os.path.join(REPO, 'benchmarks', script),
                           '--help'], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f'{script}: error: uwr is not installed for {sys.executable}; run it with '
        '.venv/bin/python (./scripts/setup_venv makes .venv)'], done.stderr
