"""The local pool's workers end with the runner, even when the runner is killed (SIGKILL)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

SCRIPT = textwrap.dedent("""
    import os, sys, time
    from unisteer.experiments.backends import LocalPool

    def hold(path):
        with open(path, "w") as f:
            f.write(str(os.getpid()))
        time.sleep(600)
        return 0.0

    if __name__ == "__main__":
        for _ in LocalPool(1).run(hold, [("job", (sys.argv[1],))]):
            pass
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_killed_runner_leaves_no_worker(tmp_path):
    script, pid_file = tmp_path / "runner.py", tmp_path / "worker.pid"
    script.write_text(SCRIPT)
    runner = subprocess.Popen([sys.executable, str(script), str(pid_file)])
    worker = None
    try:
        # generous limits, reached only on failure: a loaded host may take long to start a worker
        deadline = time.monotonic() + 300
        while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        worker = int(pid_file.read_text())
        assert _alive(worker)
        runner.send_signal(signal.SIGKILL)
        runner.wait()
        deadline = time.monotonic() + 120
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the pool worker outlived its killed runner"
    finally:
        runner.kill()
        if worker is not None and _alive(worker):  # the failure case: do not leave it behind
            os.kill(worker, signal.SIGKILL)
