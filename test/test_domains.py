"""Domain ids reserved across processes: two runs at once never share one."""

import os
import subprocess
import sys

import domains
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def test_an_id_another_process_holds_is_never_handed_out(tmp_path, monkeypatch):
    lock_dir = str(tmp_path / 'locks')  # a directory of our own: exhausting it harms no run
    monkeypatch.setattr(domains, 'LOCK_DIR', lock_dir)
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, domains; print(domains.reserve(3), flush=True); '
         'sys.stdin.read()'], cwd=HERE, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        text=True, env={**os.environ, 'PYTHONPATH': HERE, 'UWR_DOMAIN_LOCK_DIR': lock_dir})
    try:
        first = int(holder.stdout.readline())
        theirs = {first, first + 1, first + 2}
        ours = []
        with pytest.raises(RuntimeError, match='no 1 free consecutive ROS domain ids'):
            while True:
                ours.append(domains.reserve())
        assert len(ours) == len(set(ours)) and not theirs & set(ours)
        assert set(ours) | theirs == set(domains.DOMAIN_IDS)
    finally:
        domains.release_all()
        holder.stdin.close()
        holder.wait(timeout=10)
    assert domains.reserve(3)  # given back by the holder's exit and by release_all()
