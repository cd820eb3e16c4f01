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
    # the locks alone: which ids other tests' processes run on now is the next test's matter
    monkeypatch.setattr(domains, 'in_use', set)
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, domains; print(domains.reserve(3), flush=True); '
         'sys.stdin.read()'], cwd=HERE, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        text=True, env={**os.environ, 'UWR_DOMAIN_LOCK_DIR': lock_dir,
                        'PYTHONPATH': os.pathsep.join(
                            filter(None, [HERE, os.environ.get('PYTHONPATH')]))})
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


@pytest.mark.parametrize('how', ['environment', 'option', 'option='])
def test_an_id_a_live_process_still_runs_on_is_never_handed_out(tmp_path, monkeypatch, how):
    """Its lock given back, an id is still not handed out while a process runs on it (a
    launcher's nodes still stopping); once that process is gone, it is."""
    ours = domains.reserve()  # held in the real lock directory: no other run starts on it
    descriptor = domains._held.pop(ours)
    try:
        monkeypatch.setattr(domains, 'LOCK_DIR', str(tmp_path / 'locks'))
        monkeypatch.setattr(domains, '_order', [ours])  # the only id to hand out
        arguments = {'environment': [], 'option': ['--domain-id', str(ours)],
                     'option=': [f'--domain-id={ours}']}[how]
        env = dict(os.environ, ROS_DOMAIN_ID=str(ours)) if how == 'environment' else {
            key: value for key, value in os.environ.items() if key != 'ROS_DOMAIN_ID'}
        runner = subprocess.Popen([sys.executable, '-c',
                                   'import sys; print("up", flush=True); sys.stdin.read()',
                                   *arguments], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  env=env, text=True)
        try:
            # its own word that it runs: Popen returns once exec is past its point of no
            # return, before the kernel has set the new command line (/proc showed it empty
            # in one loaded run)
            assert runner.stdout.readline() == 'up\n'
            assert ours in domains.in_use()
            with pytest.raises(RuntimeError, match='no 1 free consecutive ROS domain ids'):
                domains.reserve()
        finally:
            runner.stdin.close()
            runner.wait(timeout=10)
        assert domains.reserve() == ours
        domains.release_all()
    finally:
        domains._held[ours] = descriptor  # given back by conftest at the test's end
