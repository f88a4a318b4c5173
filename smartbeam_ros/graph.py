"""Node processes started as `ros2 run` would start them, and supervised.

Executables are looked up as `ros2 run smartbeam_ros <exe>` does
(``locations.find_executable``). Every process a :class:`Graph` starts is
stopped by it (SIGINT first, SIGKILL after a grace period), and only those
processes, by their pid. Each one is also told by the kernel when its
parent dies (PR_SET_PDEATHSIG: SIGTERM), so nodes never outlive a launcher
that was killed. Which nodes a run starts, and when it is over, is the
application layer's business (``experiment``).
"""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass

from .locations import check_domain_id, find_executable, with_fastdds_profile


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent thread goes (Linux prctl)."""
    import ctypes
    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass  # not Linux: the launcher's own signal handling still stops them


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    env = dict(os.environ)
    # Loopback unless the user chose otherwise: never multicast on the network.
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    check_domain_id(env.get('ROS_DOMAIN_ID'), 'ROS_DOMAIN_ID')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(check_domain_id(domain_id))
    env.setdefault('PYTHONUNBUFFERED', '1')
    with_fastdds_profile(env)
    return env


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log_path: str

    def tail(self, n: int = 5) -> str:
        """The last ``n`` lines of the log that say something (not the CPU report)."""
        from .node_params import PROCESS_CPU_LOG
        try:
            with open(self.log_path, encoding='utf-8', errors='replace') as f:
                text = [line for line in f.read().strip().splitlines()
                        if not line.startswith(PROCESS_CPU_LOG)]
        except OSError:
            return ''
        return ' | '.join(text[-n:])

    def log_lines(self, *markers: str) -> list[str]:
        """Every line of the process's log that holds one of ``markers``, each from there on."""
        found = []
        try:
            with open(self.log_path, encoding='utf-8', errors='replace') as f:
                for line in f:
                    for marker in markers:
                        at = line.find(marker)
                        if at >= 0:
                            found.append(line[at:].strip())
                            break
        except OSError:
            pass
        return found


def scheduling_findings(procs) -> dict[str, list[str]]:
    """{node: lines} of each process whose log says it runs without the real-time scheduling it
    was given: a setting it could not apply, or SCHED_FIFO given up after a runaway thread
    (nodes.common). Either stays so for the process's life. Each line once (cpu_dma_latency
    is requested, and refused, at every run of a graph that stays up)."""
    from .node_params import FIFO_DROPPED_LOG, REALTIME_NOT_APPLIED_LOG
    lines = {p.name: list(dict.fromkeys(p.log_lines(REALTIME_NOT_APPLIED_LOG, FIFO_DROPPED_LOG)))
             for p in procs}
    return {name: found for name, found in lines.items() if found}


def node_cpu_s(procs) -> dict[str, float]:
    """{node: CPU seconds its process used} of each process that reported it at its end (the
    last PROCESS_CPU_LOG line of its log; a node that was killed reports nothing)."""
    from .node_params import PROCESS_CPU_LOG
    out = {}
    for p in procs:
        lines = p.log_lines(PROCESS_CPU_LOG)
        if lines:
            try:
                out[p.name] = float(lines[-1][len(PROCESS_CPU_LOG):].split()[0])
            except (ValueError, IndexError):
                pass   # a line cut short by a crash: no number
    return out


class Graph:
    """A supervised set of node processes."""

    def __init__(self, env: dict[str, str], log_dir: str):
        from .node_params import PROCESS_CPU_ENV
        self.env = dict(env, **{PROCESS_CPU_ENV: '1'})   # node_cpu_s reads what they report
        self.log_dir = log_dir
        self.procs: list[Proc] = []

    def start(self, exe: str, node_args: list[str], name: str | None = None,
              on_line=None) -> Proc:
        name = name or exe
        log_path = os.path.join(self.log_dir, f'{name}.log')
        log = open(log_path, 'w', encoding='utf-8')
        cmd = [find_executable(exe)] + node_args
        popen = subprocess.Popen(cmd, env=self.env, stdout=subprocess.PIPE if on_line else log,
                                 stderr=log, stdin=subprocess.DEVNULL, text=True,
                                 start_new_session=True, preexec_fn=_die_with_parent)
        proc = Proc(name, popen, log_path)
        self.procs.append(proc)
        if on_line:
            def pump():
                for line in popen.stdout:
                    log.write(line)
                    log.flush()
                    on_line(line.rstrip('\n'))
            threading.Thread(target=pump, daemon=True).start()
        return proc

    def failed(self) -> list[Proc]:
        return [p for p in self.procs if p.popen.poll() not in (None, 0)]

    def alive(self) -> list[Proc]:
        return [p for p in self.procs if p.popen.poll() is None]

    def stop(self, procs=None, grace: float = 5.0) -> None:
        procs = [p for p in (procs or self.procs) if p.popen.poll() is None]
        for p in procs:
            try:
                p.popen.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass
        end = time.monotonic() + grace
        for p in procs:
            try:
                p.popen.wait(timeout=max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()
