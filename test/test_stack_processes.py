"""Process handling of ``hydro-stack`` (issue 8, item 9), tried as a user would: a terminal's Ctrl-C, a kill.

- Every child runs in its own session, so a Ctrl-C in the terminal (SIGINT to the foreground
  process group) reaches ``hydro-stack`` only, which stops the nodes and then the recorder.
- A ``hydro-stack`` killed with SIGKILL leaves no orphans: its children exit by themselves.
- No ``preexec_fn``: the children's scheduling is set by an exec wrapper.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from hydro_bringup import stack
from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env, wait_until

HYDRO_STACK = str(Path(PYTHON).parent / "hydro-stack")
CHILDREN = {"plant", "trajectory", "controller", "recorder"}


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, exited but not yet reaped, counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


class StackProcess:
    """``hydro-stack`` started in its own process group, as a shell starts a foreground job."""

    def __init__(self, tmp: Path, *args: str, sigint_ignored: bool = False) -> None:
        self.err_path = tmp / "stack.err"
        self._err = self.err_path.open("w")
        cmd = [HYDRO_STACK, "--config", str(CONFIG), "--out", str(tmp / "out"), *args]
        if sigint_ignored:  # as a shell without job control starts `hydro-stack ... &`
            cmd = ["sh", "-c", 'trap "" INT; exec "$@"', "sh", *cmd]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self._err, stdin=subprocess.DEVNULL,
                                     env=ros_env(ros_domain()), start_new_session=True)
        self.children: dict[str, int] = {}

    def stderr(self) -> str:
        self._err.flush()
        return self.err_path.read_text(errors="replace")

    def wait_connected(self, timeout: float = 120.0) -> None:
        def connected() -> bool:
            if self.proc.poll() is not None:
                raise AssertionError(f"hydro-stack exited with {self.proc.returncode}:\n{self.stderr()}")
            return "graph connected" in self.stderr()
        wait_until(connected, timeout, "hydro-stack's graph to connect", poll=0.1)
        self.children = {m[1]: int(m[2]) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", self.stderr())}

    def cleanup(self) -> None:
        """Whatever happened: stop hydro-stack and every child it started, by PID."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pid in self.children.values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        self._err.close()


@pytest.fixture
def tmp_stack(tmp_path: Path) -> Any:
    started: list[StackProcess] = []

    def start(*args: str, sigint_ignored: bool = False) -> StackProcess:
        started.append(StackProcess(tmp_path, *args, sigint_ignored=sigint_ignored))
        return started[-1]

    yield start
    for s in started:
        s.cleanup()


def test_ctrl_c_in_the_terminal_stops_the_recorder_last(tmp_stack: Any, tmp_path: Path) -> None:
    s = tmp_stack("--mode", "realtime", "--duration", "60", "--bag", str(tmp_path / "bag"))
    s.wait_connected()
    assert set(s.children) == CHILDREN, s.stderr()
    for name, pid in s.children.items():
        assert os.getsid(pid) == pid, f"{name} is not in its own session"
        assert os.getpgid(pid) != os.getpgid(s.proc.pid), name
    # the scheduling the wrapper set before exec (plan(): realtime loop nodes first)
    assert os.getpriority(os.PRIO_PROCESS, s.children["plant"]) == stack.REALTIME_NICE["plant"]
    assert os.getpriority(os.PRIO_PROCESS, s.children["trajectory"]) == stack.REALTIME_NICE["trajectory"]
    time.sleep(1.0)  # a second of realtime running
    os.killpg(os.getpgid(s.proc.pid), signal.SIGINT)  # what the terminal does on Ctrl-C
    gone: dict[str, float] = {}
    deadline = time.monotonic() + 60.0
    while len(gone) < len(s.children) and time.monotonic() < deadline:
        for name, pid in s.children.items():
            if name not in gone and not alive(pid):
                gone[name] = time.monotonic()
        time.sleep(0.002)
    assert set(gone) == CHILDREN, f"still running: {CHILDREN - set(gone)}\n{s.stderr()}"
    assert max(gone, key=gone.__getitem__) == "recorder", gone
    s.proc.wait(timeout=60)
    assert "interrupted" in s.stderr()
    assert "Traceback" not in s.stderr()


def test_sigint_stops_a_stack_started_with_it_ignored(tmp_stack: Any) -> None:
    """`kill -INT` stops a hydro-stack that a shell started in the background (SIGINT inherited ignored)."""
    s = tmp_stack("--mode", "realtime", "--duration", "60", sigint_ignored=True)
    s.wait_connected()
    time.sleep(0.5)
    os.kill(s.proc.pid, signal.SIGINT)
    s.proc.wait(timeout=30)
    assert "interrupted" in s.stderr() and "Traceback" not in s.stderr(), s.stderr()
    wait_until(lambda: not any(alive(pid) for pid in s.children.values()), 30.0,
               f"the children of the stopped hydro-stack to exit ({s.children})", poll=0.05)


def test_killed_hydro_stack_leaves_no_orphans(tmp_stack: Any) -> None:
    s = tmp_stack("--mode", "lockstep", "--duration", "600")
    s.wait_connected()
    assert set(s.children) == CHILDREN - {"recorder"}
    assert all(alive(pid) for pid in s.children.values())
    s.proc.kill()  # SIGKILL: hydro-stack cannot stop anything itself
    s.proc.wait()
    wait_until(lambda: not any(alive(pid) for pid in s.children.values()), 30.0,
               f"the children of a killed hydro-stack to exit ({s.children})", poll=0.05)


def test_children_start_without_preexec_fn(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    seen: list[dict[str, Any]] = []

    class FakePopen:
        pid = 12345

        def __init__(self, cmd: list[str], **kwargs: Any) -> None:
            seen.append({"cmd": cmd, **kwargs})

    monkeypatch.setattr(stack.subprocess, "Popen", FakePopen)
    opts = stack.StackOptions(config=CONFIG, mode="realtime", fifo_priority=10, bag=tmp_path / "bag")
    for launch in stack.plan(opts):
        stack.NodeProcess(launch, CONFIG, tmp_path, {})
    assert len(seen) == 4
    for call in seen:
        assert call.get("preexec_fn") is None and call["start_new_session"] is True
        assert call["cmd"][1:5] == ["-m", "hydro_bringup.spawn", "--parent", str(os.getpid())]
    plant = next(c["cmd"] for c in seen if "hydro_plant.plant_node" in c["cmd"])
    assert plant[5:8] == ["--nice", "-5", "--"]  # the niceness by the wrapper, SCHED_FIFO by the node itself
    assert "plant:thread_priority:=10" in plant
    trajectory = next(c["cmd"] for c in seen if "hydro_trajectory.trajectory_node" in c["cmd"])
    assert "trajectory:thread_priority:=10" in trajectory  # the loop's own: below it, its points starve


def test_spawn_wrapper_refuses_a_dead_parent_and_reports_a_missing_command() -> None:
    env = dict(os.environ)
    code = subprocess.run([PYTHON, "-m", "hydro_bringup.spawn", "--parent", "1", "--", "/bin/true"], env=env,
                          timeout=30, check=False).returncode
    assert code == 1  # our parent is not PID 1: the wrapper exits instead of running an orphan
    proc = subprocess.run([PYTHON, "-c", "import subprocess, sys, os; sys.exit(subprocess.call([sys.executable, "
                           "'-m', 'hydro_bringup.spawn', '--parent', str(os.getpid()), '--', '/nonexistent/cmd']))"],
                          env=env, capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 127 and "cannot run /nonexistent/cmd" in proc.stderr


def test_spawn_wrapper_sets_the_cpu_affinity_the_command_inherits() -> None:
    cpu = min(os.sched_getaffinity(0))
    proc = subprocess.run([PYTHON, "-c", "import subprocess, sys, os; sys.exit(subprocess.call([sys.executable, "
                           f"'-m', 'hydro_bringup.spawn', '--parent', str(os.getpid()), '--cpus', '{cpu}', '--', "
                           "sys.executable, '-c', 'import os; print(sorted(os.sched_getaffinity(0)))']))"],
                          env=dict(os.environ), capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == f"[{cpu}]", proc.stdout + proc.stderr
    opts = stack.StackOptions(config=CONFIG, mode="realtime", duration=1.0, affinity={"plant": (cpu,)})
    launches = {launch.name: launch for launch in stack.plan(opts)}
    assert launches["plant"].cpus == (cpu,) and launches["controller"].cpus == ()
