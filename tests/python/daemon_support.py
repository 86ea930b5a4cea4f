"""Helpers the daemon tests share: start parasightd, wait for a condition."""
import subprocess
import time


def start(parasightd, *args):
    """parasightd with `args`, its output captured (read it with communicate())."""
    return subprocess.Popen([str(parasightd), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_until(predicate, timeout, what):
    end = time.time() + timeout
    while time.time() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} within {timeout} s")
