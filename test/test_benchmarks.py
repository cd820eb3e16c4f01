"""The benchmark scripts run in their short versions and print every figure (no timing checks)."""

import json
import os
import subprocess
import sys

from conftest import REPO
import pytest


def test_offline_benchmark_quick():
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'bench_offline.py'),
                           '--quick', '--json'], capture_output=True, text=True, timeout=120,
                          check=True)
    figures = json.loads(done.stdout)
    assert set(figures['controllers']) == {'rnpc', 'npc', 'smc', 'pi'}
    assert figures['baseline_noop_call_us'] > 0.0
    assert figures['closed_loop_steps_per_s'] > 0.0


@pytest.mark.ros
def test_ros_benchmark_quick():
    from ros_helpers import next_domain_id
    first = next_domain_id()
    for _ in range(3):
        next_domain_id()  # the benchmark takes four consecutive domain ids
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'bench_ros.py'),
                           '--quick', '--json', '--domain-id', str(first)],
                          capture_output=True, text=True, timeout=300, check=True)
    figures = json.loads(done.stdout)
    assert figures['ping_pong']['round_trips_per_s'] > 0.0
    assert figures['lockstep']['steps_per_s'] > 0.0
    at_100 = figures['realtime_100hz']
    assert at_100['latency_p99_s'] >= at_100['latency_p50_s'] > 0.0
    at_1k = figures['realtime_1khz']  # may overload the machine; then it says so
    assert 'failed' in at_1k or at_1k['latency_p99_s'] >= at_1k['latency_p50_s'] > 0.0


@pytest.mark.ros
def test_bag_benchmark_quick():
    from ros_helpers import next_domain_id
    first = next_domain_id()
    next_domain_id()  # the benchmark takes two consecutive domain ids
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'bench_bag.py'),
                           '--quick', '--json', '--domain-id', str(first)],
                          capture_output=True, text=True, timeout=300, check=True)
    figures = json.loads(done.stdout)
    slowest = figures['recorder']['tried'][0]
    assert slowest['lost'] == 0 and slowest['received'] == slowest['sent'] > 1000
    assert figures['recorder']['cpu_s_per_1000_msgs'] > 0.0
    assert figures['baseline_counter']['tried']
    decode = figures['decode']
    assert decode['ratio_fields'] > 3.0  # a ratio in the same run, not a time


@pytest.mark.ros
def test_station_benchmark_quick():
    from ros_helpers import next_domain_id
    first = next_domain_id()
    for _ in range(3):
        next_domain_id()  # the benchmark takes four consecutive domain ids
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'bench_station.py'),
                           '--quick', '--json', '--domain-id', str(first)],
                          capture_output=True, text=True, timeout=600, check=True)
    figures = json.loads(done.stdout)
    realtime = figures['realtime_100hz']
    assert realtime['station_latency_p99_s'] >= realtime['station_latency_p50_s'] > 0.0
    assert realtime['ratio_p50'] > 0.0
    assert figures['lockstep']['metrics_equal']  # the same trajectory through the bridge
    assert figures['lockstep']['bridge_steps_per_s'] > 0.0
