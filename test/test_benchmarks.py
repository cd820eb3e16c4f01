"""The benchmark scripts run in their short versions and print every figure (no timing checks)."""

import json
import os
import subprocess
import sys

from conftest import REPO


def test_offline_benchmark_quick():
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'bench_offline.py'),
                           '--quick', '--json'], capture_output=True, text=True, timeout=120,
                          check=True)
    figures = json.loads(done.stdout)
    assert set(figures['controllers']) == {'rnpc', 'npc', 'smc', 'pi'}
    assert figures['baseline_noop_call_us'] > 0.0
    assert figures['closed_loop_steps_per_s'] > 0.0
