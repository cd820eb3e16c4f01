"""Benchmark: the recorder and the bag analysis, each next to a baseline of the same run.

Recorder: a publisher process sends state-sized Odometry (serialized once, 724 B) at a
fixed rate for a few seconds; the highest rate at which uwr_recorder's bag holds every
message is its sustained rate, with its CPU time per 1000 messages. Baseline: the same
search for a bare rclpy subscriber process that only counts (one callback per message).
Analysis: state messages decoded per second by the analysis's decoder (the nodes' own,
validating), and into numpy columns by uwr_bag.decode, next to rosbags' generic
deserializer on the same messages, the three timed in interleaved rounds (best of each).
Identification: uwr_identify on a 20 s, 100 Hz bag (states, thruster states, commands of a
simulated excitation run with sensor noise): reading it and fitting, in-process, next to
reading it alone for uwr_analyze (load_loop); and the console script end to end.
Usage: python benchmarks/bench_bag.py [--quick] [--json] [--domain-id N]
"""

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

from uwr_msgs_json.ros.executables import find_executable

TOPIC = '/uwr/state'


def _env(domain_id: int) -> dict:
    from uwr_msgs_json.ros.environment import discovery_environment
    return discovery_environment(dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))


def _state_bytes() -> bytes:
    from uwr_msgs_json.cdr import encode_state
    return encode_state(123_456_789, 0.1, 0.2)


def publisher(domain_id: int, rate: float, duration: float) -> None:
    """Publish state-sized messages at rate for duration, then print how many went out."""
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.duration import Duration

    from uwr_msgs_json import contract
    from uwr_msgs_json.ros.middleware import end_process_keeping_participant
    from uwr_msgs_json.ros.qos import qos_profile
    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node('uwr_bench_publisher')
    pub = node.create_publisher(Odometry, TOPIC, qos_profile(contract.STATE))
    data = _state_bytes()
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)
    sent = 0
    start = time.monotonic()
    while True:
        elapsed = time.monotonic() - start
        if elapsed >= duration:
            break
        due = int(elapsed * rate)
        while sent < due:
            pub.publish(data)
            sent += 1
        time.sleep(0.0005)
    pub.wait_for_all_acked(Duration(seconds=5))
    print(json.dumps({'sent': sent, 'seconds': time.monotonic() - start}), flush=True)
    end_process_keeping_participant(0)  # as the counter does, and for the same reason


def counter(domain_id: int) -> None:
    """The baseline: a bare rclpy subscriber counting raw messages until SIGINT."""
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from uwr_msgs_json import contract
    from uwr_msgs_json.ros.middleware import end_process_keeping_participant
    from uwr_msgs_json.ros.qos import qos_profile
    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node('uwr_bench_counter')
    count = [0]

    def on_message(_data):
        count[0] += 1

    def tell() -> None:  # the count so far: what the benchmark reads, however this ends
        print(json.dumps({'received': count[0]}), flush=True)
    node.create_subscription(Odometry, TOPIC, on_message, qos_profile(contract.STATE, 'observer'),
                             raw=True)
    node.create_timer(0.1, tell)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    tell()
    # Deleting the participant while the publisher's goes away can deadlock in Fast DDS 2.14
    # (the nodes leave it to the OS for the same reason): the count is out, so go.
    end_process_keeping_participant(0)


def _cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _one_rate(kind: str, domain_id: int, rate: float, duration: float, folder: str) -> dict:
    env = _env(domain_id)
    bag = os.path.join(folder, f'{kind}-{int(rate)}')
    if kind == 'recorder':
        receiver = [find_executable('uwr_recorder', interpreter_first=True),
                    '--ros-args', '-p', f'output:={bag}', '-p', f'topics:=[{TOPIC}]']
    else:
        receiver = [sys.executable, __file__, '--counter', '--domain-id', str(domain_id)]
    process = subprocess.Popen(receiver, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True)
    try:
        time.sleep(1.0)
        cpu_before = _cpu_seconds(process.pid)
        sent = json.loads(subprocess.run(
            [sys.executable, __file__, '--publisher', '--domain-id', str(domain_id), '--rate',
             str(rate), '--duration', str(duration)], env=env, capture_output=True, text=True,
            timeout=120, check=True).stdout)['sent']
        time.sleep(0.5)
        cpu = _cpu_seconds(process.pid) - cpu_before
    finally:
        process.send_signal(signal.SIGINT)
        try:
            output = process.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:  # the counter said its count already: take it
            process.kill()
            output = process.communicate()[0]
    if kind == 'recorder':
        from uwr_bag.reader import BagReader
        received = sum(1 for _ in BagReader(bag).messages([TOPIC]))
    else:
        received = json.loads(output.strip().splitlines()[-1])['received']
    return {'rate': rate, 'sent': sent, 'received': received, 'lost': sent - received,
            'cpu_s_per_1000': 1000.0 * cpu / max(1, received)}


def sustained(kind: str, domain_id: int, rates, duration: float, folder: str) -> dict:
    """The highest rate of rates with zero loss (rates tried in order, stop at first loss)."""
    tried, best = [], None
    for rate in rates:
        result = _one_rate(kind, domain_id, rate, duration, folder)
        tried.append(result)
        if result['lost'] != 0:
            break
        best = result
    return {'sustained_msgs_per_s': best['rate'] if best else 0.0,
            'cpu_s_per_1000_msgs': best['cpu_s_per_1000'] if best else None, 'tried': tried}


def best_time(function, repeats: int = 3) -> float:
    """The shortest of `repeats` timings of function() [s]."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return min(times)


def best_times(functions, rounds: int) -> list:
    """The shortest timing of each of functions [s], over rounds in which each runs once in
    turn: a stretch of load then slows every one of them, not the one it fell on."""
    best = [float('inf')] * len(functions)
    for _ in range(rounds):
        for index, function in enumerate(functions):
            started = time.perf_counter()
            function()
            best[index] = min(best[index], time.perf_counter() - started)
    return best


def decode_rates(count: int, rounds: int = 3) -> dict:
    """Messages/s, same messages: the analysis's decoder (the nodes' own, uwr_msgs_json.cdr,
    validating every field), uwr_bag.decode's numpy columns (every field), rosbags."""
    from uwr_bag.decode import decode_columns
    from uwr_bag.msgdefs import typestore
    from uwr_msgs_json import cdr
    store = typestore()
    generic = store.deserialize_cdr(_state_bytes(), 'nav_msgs/msg/Odometry')
    messages = []
    for index in range(count):
        generic.header.stamp.nanosec = index
        generic.pose.pose.position.x = (index % 1000) * 1e-3  # valid: within the 100 m limit
        messages.append(store.serialize_cdr(generic, 'nav_msgs/msg/Odometry').tobytes())
    decode_columns('nav_msgs/msg/Odometry', messages[:10])  # warm the layout cache

    analysis, columnar, theirs = (count / seconds for seconds in best_times([
        lambda: [cdr.decode_state(m) for m in messages],
        lambda: decode_columns('nav_msgs/msg/Odometry', messages),
        lambda: [store.deserialize_cdr(m, 'nav_msgs/msg/Odometry').pose.pose.position.x
                 for m in messages]], rounds))
    return {'messages': count, 'analysis_msgs_per_s': analysis,
            'columnar_msgs_per_s': columnar, 'rosbags_msgs_per_s': theirs,
            'ratio_analysis': analysis / theirs, 'ratio_columnar': columnar / theirs}


def identification(folder: str) -> dict:
    """Seconds to identify a 20 s, 100 Hz bag: in-process (read + fit, best of 3), reading
    it alone (the baseline), and `uwr_identify --json` as a user runs it."""
    from dataclasses import replace

    from uwr_bag.analysis import load_loop
    from uwr_bag.identify import load_samples
    from uwr_control.identification import identify
    from uwr_control.trajectory import CosinePath, SweepSettings, make_path
    from uwr_sim.closed_loop import PlantConfig
    from uwr_sim.identification_study import simulated_samples, write_samples_bag
    plant = replace(PlantConfig(scenario='constant'), noise_std_x=5e-4, noise_std_xdot=2e-3,
                    noise_std_omega=0.5)
    samples = simulated_samples(plant, make_path(CosinePath(), SweepSettings('excitation')))
    bag = write_samples_bag(os.path.join(folder, 'identify_bag'), samples)
    read_and_fit = best_time(lambda: identify([load_samples(bag)]))
    read = best_time(lambda: load_loop(bag))
    started = time.perf_counter()
    subprocess.run([find_executable('uwr_identify', interpreter_first=True), bag,
                    '--json'], check=True, capture_output=True, timeout=120)
    return {'samples': len(samples.t), 'identify_s': read_and_fit, 'read_s': read,
            'ratio_to_read': read_and_fit / read,
            'console_script_s': time.perf_counter() - started}


def measure(quick: bool, domain_id: int) -> dict:
    """Every figure of this benchmark."""
    rates = [2_000] if quick else [5_000, 10_000, 20_000, 30_000, 40_000, 60_000]
    duration = 1.0 if quick else 3.0
    with tempfile.TemporaryDirectory() as folder:
        baseline = sustained('counter', domain_id, rates, duration, folder)
        recorder = sustained('recorder', domain_id + 1, rates, duration, folder)
        identified = identification(folder)
    ratio = (recorder['sustained_msgs_per_s'] / baseline['sustained_msgs_per_s']
             if baseline['sustained_msgs_per_s'] else None)
    return {'machine': f'{platform.machine()}, {os.cpu_count()} cores, Python '
                       f'{platform.python_version()}',
            'message_bytes': len(_state_bytes()),
            'baseline_counter': baseline, 'recorder': recorder,
            'recorder_over_baseline': ratio,
            'decode': decode_rates(*((20_000, 7) if quick else (200_000, 3))),
            'identification': identified}


def main() -> None:
    """Run and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short runs (CI)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.add_argument('--domain-id', type=int, default=70, help='first of 2 domain ids')
    parser.add_argument('--publisher', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--counter', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--rate', type=float, default=1000.0, help=argparse.SUPPRESS)
    parser.add_argument('--duration', type=float, default=1.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        return publisher(args.domain_id, args.rate, args.duration)
    if args.counter:
        return counter(args.domain_id)
    figures = measure(args.quick, args.domain_id)
    if args.json:
        print(json.dumps(figures, indent=2))
        return None
    for kind in ('baseline_counter', 'recorder'):
        item = figures[kind]
        print(f'{kind}: {item["sustained_msgs_per_s"]:.0f} msg/s with zero loss, '
              f'{item["cpu_s_per_1000_msgs"]} CPU s per 1000 msgs; tried '
              + ', '.join(f'{t["rate"]:.0f}/s lost {t["lost"]}' for t in item['tried']))
    print(f'recorder / bare subscriber: {figures["recorder_over_baseline"]}')
    decode = figures['decode']
    print(f'decode: analysis (the nodes\' decoders) {decode["analysis_msgs_per_s"]:.0f} msg/s, '
          f'numpy columns {decode["columnar_msgs_per_s"]:.0f} msg/s (every field); rosbags '
          f'{decode["rosbags_msgs_per_s"]:.0f} msg/s; ratios {decode["ratio_analysis"]:.1f}x, '
          f'{decode["ratio_columnar"]:.1f}x')
    found = figures['identification']
    print(f'identification of a {found["samples"]}-sample bag: {found["identify_s"]:.3f} s '
          f'(reading it alone {found["read_s"]:.3f} s, {found["ratio_to_read"]:.1f}x); '
          f'uwr_identify end to end {found["console_script_s"]:.2f} s')
    print(f'machine: {figures["machine"]}')
    return None


if __name__ == '__main__':
    sys.exit(main())
