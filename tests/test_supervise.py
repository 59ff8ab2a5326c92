"""Stopping child processes: the one terminate-then-kill routine, bounded in time."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from cosim.supervise import describe_exit, stop_process, stop_processes

IGNORES_TERM = ("import signal, sys, time\n"
                "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                "print('ready', flush=True)\n"
                "time.sleep(60)\n")


def start(code: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"        # its signal handler is installed
    return p


def test_a_process_that_leaves_on_sigterm_is_not_killed():
    p = start("print('ready', flush=True)\nimport time\ntime.sleep(60)\n")
    t0 = time.monotonic()
    assert stop_process(p, grace=5.0) == -signal.SIGTERM
    assert time.monotonic() - t0 < 2.0
    p.stdout.close()


def test_a_process_that_ignores_sigterm_is_killed_after_the_grace():
    p = start(IGNORES_TERM)
    t0 = time.monotonic()
    assert stop_process(p, grace=0.5) == -signal.SIGKILL
    assert 0.4 < time.monotonic() - t0 < 3.0
    assert "SIGKILL" in describe_exit(p.returncode)
    p.stdout.close()


def test_many_processes_are_stopped_together_and_an_exited_one_keeps_its_code():
    done = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    done.wait(10)
    stubborn = [start(IGNORES_TERM) for _ in range(3)]
    t0 = time.monotonic()
    codes = stop_processes([done, *stubborn], grace=0.5, wait_first=0.2)
    assert codes == [3] + [-signal.SIGKILL] * 3
    assert time.monotonic() - t0 < 1.8                    # the waits overlap, not 3 × 0.7 s
    for p in stubborn:
        p.stdout.close()
