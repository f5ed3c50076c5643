"""A restarted process does not take the participant id of a killed one (hydro_ros.middleware).

The mechanism on a stand-in for ``/dev/shm`` (which ids count as dead, that their ports are held
and let go), then the effect with real processes: a subscriber started after a killed one gets
its first message from a running 1 kHz publisher within a fraction of a second (1.4-3.4 s when it
took the dead process's id, docs/safety.md "Restarts").
"""

from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import textwrap
from pathlib import Path

import pytest

from hydro_ros import middleware
from hydro_ros.middleware import DOMAIN_GAIN, PORT_BASE, USER_UNICAST, DeadParticipantIds, dead_participant_ids
from ros_helpers import PYTHON, ros_domain, ros_env

DOMAIN = 7


def user_port(pid: int, domain: int = DOMAIN) -> int:
    return PORT_BASE + DOMAIN_GAIN * domain + USER_UNICAST + 2 * pid


def make_port(shm: Path, pid: int, lock_file: bool = True) -> Path:
    (shm / f"fastrtps_port{user_port(pid)}").write_bytes(b"\0" * 64)
    el = shm / f"fastrtps_port{user_port(pid)}_el"
    if lock_file:
        el.touch()
    return el


def bindable(port: int) -> bool:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        sock.close()


def test_dead_ids_are_the_ports_without_a_live_listener(tmp_path: Path) -> None:
    live = make_port(tmp_path, 0)
    make_port(tmp_path, 2)  # its listener was killed: the lock file is there, unlocked
    make_port(tmp_path, 5, lock_file=False)
    fd = os.open(live, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a live listener holds its lock
        assert dead_participant_ids(DOMAIN, tmp_path) == [2, 5]
    finally:
        os.close(fd)
    assert dead_participant_ids(DOMAIN, tmp_path) == [0, 2, 5]
    assert dead_participant_ids(DOMAIN + 1, tmp_path) == []  # another domain's ports


def test_the_dead_ids_ports_are_held_until_released(tmp_path: Path) -> None:
    el = make_port(tmp_path, 3)
    env = {"ROS_DOMAIN_ID": str(DOMAIN), middleware.PROFILES_VARIABLE: str(middleware.PROFILES_FILE),
           middleware.FRESH_ID_VARIABLE: "1"}
    metatraffic = PORT_BASE + DOMAIN_GAIN * DOMAIN + middleware.METATRAFFIC_UNICAST + 2 * 3
    assert bindable(metatraffic) and bindable(user_port(3))  # the check below can fail
    guard = DeadParticipantIds(env, tmp_path)
    try:
        assert guard.skipped == [3]
        assert not bindable(metatraffic) and not bindable(user_port(3))
        fd = os.open(el, os.O_RDONLY)
        with pytest.raises(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the shared-memory listener lock too
        os.close(fd)
    finally:
        guard.release()
    guard.release()
    assert bindable(metatraffic) and bindable(user_port(3))
    # a user's own profiles file (other ports, perhaps), or the option off: nothing is skipped
    assert DeadParticipantIds({"ROS_DOMAIN_ID": str(DOMAIN), middleware.PROFILES_VARIABLE: "/x.xml",
                               middleware.FRESH_ID_VARIABLE: "1"}, tmp_path).skipped == []
    off = {"ROS_DOMAIN_ID": str(DOMAIN), middleware.PROFILES_VARIABLE: str(middleware.PROFILES_FILE)}
    assert DeadParticipantIds(off, tmp_path).skipped == []


def test_nothing_is_skipped_when_too_few_ids_would_be_left(tmp_path: Path) -> None:
    for pid in range(middleware.PARTICIPANT_IDS - middleware.MIN_FRESH_IDS + 1):
        make_port(tmp_path, pid)
    env = {"ROS_DOMAIN_ID": str(DOMAIN), middleware.PROFILES_VARIABLE: str(middleware.PROFILES_FILE),
           middleware.FRESH_ID_VARIABLE: "1"}
    guard = DeadParticipantIds(env, tmp_path)
    guard.release()
    assert guard.skipped == []


#: a process as ``run_node`` starts one (the hydro profiles, the dead ids skipped), its node named NODE
START = textwrap.dedent("""
    import os, signal, sys, time, rclpy
    from hydro_ros.middleware import DeadParticipantIds, use_hydro_profiles
    from hydro_ros.executor import LeanExecutor
    from hydro_ros.node import qos
    from std_msgs.msg import Float64MultiArray
    use_hydro_profiles()
    ids = DeadParticipantIds()
    rclpy.init()
    node = rclpy.create_node(NODE)
    ids.release()
    ex = LeanExecutor(); ex.add_node(node)
""")

PUBLISHER = START.replace("NODE", '"long_lived_writer"') + textwrap.dedent("""
    pub = node.create_publisher(Float64MultiArray, "ids_probe", qos(10))
    msg = Float64MultiArray(data=[0.0])
    node.create_timer(0.001, lambda: pub.publish(msg))
    print("up", flush=True)
    while True:
        ex.spin_once(0.1)
""")

#: started fresh: prints the seconds from its reader matching the writer to the first message, then
#: kills itself (SIGKILL: no goodbye, its participant's ports stay behind as a crash leaves them)
SUBSCRIBER = START.replace("NODE", '"restarted_reader"') + textwrap.dedent("""
    got = []
    sub = node.create_subscription(Float64MultiArray, "ids_probe", lambda m: got.append(time.monotonic()), qos(1))
    matched = None
    end = time.monotonic() + 30.0
    while not got and time.monotonic() < end:
        ex.spin_once(0.001)
        if matched is None and sub.get_publisher_count() > 0:
            matched = time.monotonic()
    print(f"{got[0] - matched:.4f}" if got and matched else "none", flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm: Fast DDS has no shared-memory transport here")
def test_a_reader_restarted_after_a_kill_gets_data_at_once(tmp_path: Path) -> None:
    domain = ros_domain()
    env = {**ros_env(domain), middleware.FRESH_ID_VARIABLE: "1"}
    # the dead ports earlier runs on this machine left in the domain (no peer of theirs lives now): past
    # 28 of them the guard steps aside, which is not what this test is about
    for pid in dead_participant_ids(domain):
        for name in (f"fastrtps_port{user_port(pid, domain)}", f"fastrtps_port{user_port(pid, domain)}_el",
                     f"sem.fastrtps_port{user_port(pid, domain)}_mutex"):
            Path("/dev/shm", name).unlink(missing_ok=True)
    pub = subprocess.Popen([PYTHON, "-c", PUBLISHER], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                           text=True)
    try:
        assert pub.stdout is not None and pub.stdout.readline().strip() == "up"
        gaps = []
        for _ in range(4):  # the first has no dead predecessor; each later one has those before it
            out = subprocess.run([PYTHON, "-c", SUBSCRIBER], env=env, capture_output=True, text=True, timeout=120)
            line = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else "none"
            assert line != "none", (out.stdout, out.stderr[-2000:])
            gaps.append(float(line))
        print(f"matched -> first message [s]: {gaps}, load {os.getloadavg()[0]:.1f}")
        # with the dead id taken again they were 1.4-3.4 s (the writer's transport reopens the port once a
        # second); a loaded machine delays a first message by far less than that
        assert max(gaps[1:]) < 0.8 * max(1.0, os.getloadavg()[0] / 2.0), gaps
    finally:
        pub.send_signal(signal.SIGINT)
        try:
            pub.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
