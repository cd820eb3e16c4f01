"""Leftover Fast DDS segments: only the empty, old ones go (they hang the next participant)."""

import os
import time

from uwr_msgs_json.ros.shm import remove_empty_segments


def test_only_empty_segments_older_than_the_age_are_removed(tmp_path):
    old = time.time() - 60
    files = {'fastrtps_port62163': b'', 'fastrtps_port7002': b'x' * 64,
             'fastrtps_port7002_el': b'', 'fastrtps_0066742947ea7fd2': b'',
             'sem.fastrtps_port7002_mutex': b'', 'other_empty': b''}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        os.utime(tmp_path / name, (old, old))
    (tmp_path / 'fastrtps_port7010').write_bytes(b'')  # empty, but just created: being sized
    removed = remove_empty_segments(10.0, str(tmp_path))
    assert sorted(removed) == ['fastrtps_0066742947ea7fd2', 'fastrtps_port62163']
    assert sorted(os.listdir(tmp_path)) == sorted(
        set(files) - set(removed) | {'fastrtps_port7010'})
    assert remove_empty_segments(10.0, str(tmp_path / 'missing')) == []
