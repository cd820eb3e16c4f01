"""Benchmark: the ROS 2 closed loop next to a bare rclpy ping-pong measured in the same run.

Figures: ping-pong round trips/s and RTT p50/p99 between two processes (state-sized
Odometry out, command-sized JointState back; back to back, and paced at 100 Hz); lockstep
control steps/s through uwr_closed_loop (three node processes); realtime state-to-command
latency p50/p99 at 100 Hz and 1 kHz and missed commands, as the sim measures them.
Usage: python benchmarks/bench_ros.py [--quick] [--json] [--domain-id N]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

PING, PONG = '/uwr_bench/ping', '/uwr_bench/pong'


def _qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def pong(domain_id: int) -> None:
    """The echo side: every Odometry ping is answered by a JointState with its stamp."""
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node('uwr_bench_pong')
    publisher = node.create_publisher(JointState, PONG, _qos())

    def echo(message):
        reply = JointState()
        reply.header.stamp = message.header.stamp
        reply.name = ['main_thruster']
        reply.velocity = [message.pose.pose.position.x]
        publisher.publish(reply)

    node.create_subscription(Odometry, PING, echo, _qos())
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def ping_pong(domain_id: int, round_trips: int, period_s: float = 0.0) -> dict:
    """Round trips per second and RTT percentiles against a pong process; with period_s,
    one ping per period (both processes idle in between, as in a realtime loop)."""
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    process = subprocess.Popen([sys.executable, __file__, '--pong', '--domain-id',
                                str(domain_id)], env=env)
    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node('uwr_bench_ping')
    received = []
    publisher = node.create_publisher(Odometry, PING, _qos())
    subscription = node.create_subscription(JointState, PONG,
                                            lambda message: received.append(1), _qos())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 30.0
        while (publisher.get_subscription_count() < 1
               or subscription.get_publisher_count() < 1):
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError('pong never matched')
        time.sleep(0.5)
        rtts = []
        message = Odometry()
        for index in range(round_trips + 100):
            target = len(received) + 1
            started = time.perf_counter()
            publisher.publish(message)
            while len(received) < target:
                executor.spin_once(timeout_sec=1.0)
            if index >= 100:
                rtts.append(time.perf_counter() - started)
            if period_s:
                time.sleep(max(0.0, started + period_s - time.perf_counter()))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        process.terminate()
        process.wait(timeout=10)
    rtts.sort()
    return {'round_trips_per_s': len(rtts) / sum(rtts),
            'rtt_p50_s': rtts[len(rtts) // 2], 'rtt_p99_s': rtts[int(0.99 * len(rtts))]}


def closed_loop(domain_id: int, mode: str, duration: float, period: float) -> dict:
    """Run uwr_closed_loop and return its sim's diagnostics and metrics."""
    out = tempfile.mkdtemp(prefix='uwr_bench_')
    command = [os.path.join(os.path.dirname(sys.executable), 'uwr_closed_loop'), '--quiet',
               '--mode', mode, '--duration', str(duration), '--control-period', str(period),
               '--out', out, '--domain-id', str(domain_id), '--no-record']
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f'uwr_closed_loop {mode} exited {done.returncode}: '
                           f'{done.stderr.strip()[-500:]}')
    with open(os.path.join(out, 'run.json')) as stream:
        run = json.load(stream)
    sim = run['diagnostics']['uwr_sim_node: plant']
    return {key: float(value) for key, value in sim.items()
            if key in ('steps_per_s', 'latency_p50_s', 'latency_p99_s', 'missed_commands',
                       'commands', 'states')} | {'rms_error_m': run['metrics']['rms_error_m']}


def measure(quick: bool, domain_id: int) -> dict:
    """Every figure, with its in-run baseline and ratio."""
    base = ping_pong(domain_id, 300 if quick else 3000)
    paced = ping_pong(domain_id, 100 if quick else 3000, period_s=0.01)  # after base
    lockstep = closed_loop(domain_id + 1, 'lockstep', 2.0 if quick else 20.0, 0.01)
    at_100 = closed_loop(domain_id + 2, 'realtime', 3.0 if quick else 60.0, 0.01)
    try:
        at_1k = closed_loop(domain_id + 3, 'realtime', 2.0 if quick else 20.0, 0.001)
    except RuntimeError as error:  # the 1 kHz loop can overload the machine: say so
        at_1k = {'failed': str(error)}
    return {
        'machine': f'{platform.machine()} {os.cpu_count()} cores, '
                   f'{platform.python_implementation()} {platform.python_version()}',
        'ping_pong': base,
        'lockstep': lockstep | {'ratio_to_ping_pong':
                                lockstep['steps_per_s'] / base['round_trips_per_s']},
        'ping_pong_100hz': paced,
        'realtime_100hz': at_100 | {'p99_ratio_to_ping_pong':
                                    at_100['latency_p99_s'] / base['rtt_p99_s'],
                                    'p99_ratio_to_paced_ping_pong':
                                    at_100['latency_p99_s'] / paced['rtt_p99_s']},
        'realtime_1khz': at_1k if 'failed' in at_1k else at_1k | {
            'p99_ratio_to_ping_pong': at_1k['latency_p99_s'] / base['rtt_p99_s']},
        'quick': quick,
    }


def main() -> None:
    """Print the figures as a markdown table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short runs (CI)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.add_argument('--domain-id', type=int, default=60, help='first of 4 domain ids')
    parser.add_argument('--pong', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.pong:
        pong(args.domain_id)
        return
    figures = measure(args.quick, args.domain_id)
    if args.json:
        print(json.dumps(figures, indent=2, sort_keys=True))
        return
    base, lock = figures['ping_pong'], figures['lockstep']
    print(f'machine: {figures["machine"]}')
    print('| figure | value | in-run baseline | ratio | target |')
    print('|---|---:|---:|---:|---:|')
    print(f'| lockstep control steps/s | {lock["steps_per_s"]:.0f} | ping-pong '
          f'{base["round_trips_per_s"]:.0f} round trips/s | {lock["ratio_to_ping_pong"]:.2f} '
          f'| >= 0.5 |')
    for key, label in (('realtime_100hz', '100 Hz'), ('realtime_1khz', '1 kHz')):
        row = figures[key]
        if 'failed' in row:
            print(f'| realtime {label} | failed: {row["failed"]} | | | |')
            continue
        print(f'| realtime {label}: state->command latency p50 / p99 | '
              f'{row["latency_p50_s"] * 1e3:.2f} / {row["latency_p99_s"] * 1e3:.2f} ms | '
              f'ping-pong RTT p50 / p99 {base["rtt_p50_s"] * 1e3:.2f} / '
              f'{base["rtt_p99_s"] * 1e3:.2f} ms | p99 {row["p99_ratio_to_ping_pong"]:.2f} '
              f'| p99 <= 1.5 |')
        if key == 'realtime_100hz':
            paced = figures['ping_pong_100hz']
            print(f'| realtime 100 Hz: p99 next to a ping-pong paced at 100 Hz | '
                  f'{row["latency_p99_s"] * 1e3:.2f} ms | paced RTT p50 / p99 '
                  f'{paced["rtt_p50_s"] * 1e3:.2f} / {paced["rtt_p99_s"] * 1e3:.2f} ms | '
                  f'p99 {row["p99_ratio_to_paced_ping_pong"]:.2f} | |')
        print(f'| realtime {label}: missed commands | {row.get("missed_commands", 0):.0f} of '
              f'{row.get("states", 0):.0f} | | | 0 at 100 Hz |')


if __name__ == '__main__':
    main()
