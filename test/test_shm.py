"""Leftover Fast DDS segments: the empty old ones and those of dead owners go (they hang the
next participant); a live owner's stay."""

import os
import time

from uwr_msgs_json.ros.middleware import remove_unfinished_segments, remove_zombie_segments


def test_only_unfinished_segments_older_than_the_age_are_removed(tmp_path):
    """Empty, too short for boost's state word, or with it 0 or 1 (as a killed creator
    leaves them: seen, a sized fastrtps_port7006 at 1): removed; initialised (2) ones,
    lock files, semaphores and young ones stay."""
    old = time.time() - 60
    state = {n: n.to_bytes(4, 'little') + bytes(60) for n in range(4)}
    files = {'fastrtps_port62163': b'', 'fastrtps_port7002': state[2],
             'fastrtps_port7006': state[1], 'fastrtps_02b62132d26ba5aa': b'\x00',
             'fastrtps_0540e8039fc18b06': state[0], 'fastrtps_31d99cc3bcb50d66': state[2],
             'fastrtps_port7009': state[3],
             'fastrtps_port7002_el': b'', 'fastrtps_0066742947ea7fd2': b'',
             'sem.fastrtps_port7002_mutex': b'', 'other_empty': b''}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        os.utime(tmp_path / name, (old, old))
    (tmp_path / 'fastrtps_port7010').write_bytes(b'')  # empty, but just created: being sized
    (tmp_path / 'fastrtps_port7011').write_bytes(state[1])  # being initialised now
    removed = remove_unfinished_segments(10.0, str(tmp_path))
    assert sorted(removed) == ['fastrtps_0066742947ea7fd2', 'fastrtps_02b62132d26ba5aa',
                               'fastrtps_0540e8039fc18b06', 'fastrtps_port62163',
                               'fastrtps_port7006']
    assert sorted(os.listdir(tmp_path)) == sorted(
        set(files) - set(removed) | {'fastrtps_port7010', 'fastrtps_port7011'})
    assert remove_unfinished_segments(10.0, str(tmp_path / 'missing')) == []


def test_segments_nobody_holds_go_and_those_a_live_process_holds_stay(tmp_path):
    """As Fast DDS marks them: a live owner holds an exclusive flock on `<segment>_el`. A
    SIGKILLed owner's lock is released by the kernel: its segment is a zombie."""
    import signal
    import subprocess
    import sys
    old = time.time() - 120
    for segment in ('fastrtps_port7002', 'fastrtps_port7003', 'fastrtps_66742947ea7fd2aa',
                    'fastrtps_port7004'):
        for name in (segment, segment + '_el', f'sem.{segment}_mutex'):
            (tmp_path / name).write_bytes(b'x')
            os.utime(tmp_path / name, (old, old))
    os.utime(tmp_path / 'fastrtps_port7004_el')  # just created: a participant starting
    holder = [sys.executable, '-c', 'import fcntl, os, sys, time\n'
              'fds = [os.open(p, os.O_RDONLY) for p in sys.argv[1:]]\n'
              '[fcntl.flock(fd, fcntl.LOCK_EX) for fd in fds]\n'
              'print("held", flush=True)\ntime.sleep(60)']
    live = subprocess.Popen([*holder, str(tmp_path / 'fastrtps_port7003_el')],
                            stdout=subprocess.PIPE, text=True)
    killed = subprocess.Popen([*holder, str(tmp_path / 'fastrtps_port7002_el')],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert live.stdout.readline() == killed.stdout.readline() == 'held\n'
        assert remove_zombie_segments(60.0, str(tmp_path)) == ['fastrtps_66742947ea7fd2aa']
        killed.send_signal(signal.SIGKILL)
        killed.wait()
        assert remove_zombie_segments(60.0, str(tmp_path)) == ['fastrtps_port7002']
        left = set(os.listdir(tmp_path))
        assert not any(name.startswith(('fastrtps_port7002', 'fastrtps_6674',
                                        'sem.fastrtps_port7002')) for name in left)
        assert {'fastrtps_port7003', 'fastrtps_port7003_el', 'sem.fastrtps_port7003_mutex',
                'fastrtps_port7004', 'fastrtps_port7004_el'} <= left
    finally:
        for process in (live, killed):
            process.kill()
            process.wait()
    assert remove_zombie_segments(60.0, str(tmp_path / 'missing')) == []
