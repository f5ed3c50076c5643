"""The hydro processes talk over UDP, never shared memory, so a restarted node hears its peers at once.

The profiles' transport variants by discovery range (hydro_ros.middleware), then the effect with real
processes: a subscriber started after a killed one (SIGKILL: no goodbye) gets its first message from
a running 1 kHz publisher, and has that publisher's node named by the graph, within a fraction of a
second. Over Fast DDS's shared memory both took 1.6-2.8 s, since the publisher kept writing into the
killed process's port (docs/safety.md "Restarts and the transport").
"""

from __future__ import annotations

import os
import signal
import subprocess
import textwrap
import xml.dom.minidom
from pathlib import Path

import pytest

from hydro_ros import middleware
from hydro_ros.middleware import PROFILES_FILE, PROFILES_VARIABLE, RANGE_VARIABLE, profiles_variant, use_hydro_profiles
from ros_helpers import PYTHON, ros_domain, ros_env


@pytest.mark.parametrize(("scope", "variant", "scope_after"), [
    ("LOCALHOST", "loopback", "SYSTEM_DEFAULT"), ("SUBNET", "udp", "SUBNET"), ("", "udp", ""),
    ("OFF", None, "OFF"), ("SYSTEM_DEFAULT", None, "SYSTEM_DEFAULT")])
def test_the_transports_follow_the_discovery_range(scope: str, variant: str | None, scope_after: str) -> None:
    env = {RANGE_VARIABLE: scope} if scope else {}
    assert use_hydro_profiles(env)
    path = Path(env[PROFILES_VARIABLE])
    assert env.get(RANGE_VARIABLE, "") == scope_after and env[middleware.USE_XML_VARIABLE] == "1"
    assert path == (profiles_variant(variant) if variant else PROFILES_FILE) and middleware.is_hydro_profiles(path)
    text = path.read_text()
    xml.dom.minidom.parseString(text)
    # the reader, writer and participant settings are the profiles file's, whatever the transports
    for setting in ("<historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>", "<leaseDuration>",
                    "<nanosec>100000000</nanosec>"):
        assert setting in text
    assert ("<useBuiltinTransports>false</useBuiltinTransports>" in text) == (variant is not None)
    assert ("<address>127.0.0.1</address>" in text) == (variant == "loopback")
    assert use_hydro_profiles(env) and env[PROFILES_VARIABLE] == str(path)  # a child process keeps the choice


def test_a_users_own_profiles_file_is_left_alone() -> None:
    env = {PROFILES_VARIABLE: "/x.xml", RANGE_VARIABLE: "LOCALHOST"}
    assert not use_hydro_profiles(env)
    assert env == {PROFILES_VARIABLE: "/x.xml", RANGE_VARIABLE: "LOCALHOST"}
    with pytest.raises(ValueError, match="shm"):
        profiles_variant("shm")


def test_a_variants_folder_not_this_users_falls_back_to_the_base_profiles_with_a_warning(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "theirs"
    folder.mkdir(mode=0o777)
    folder.chmod(0o777)  # as another user's world-writable folder in the way would be
    monkeypatch.setattr(middleware, "variants_folder", lambda: folder)
    with pytest.raises(PermissionError, match="not this user's alone"):
        profiles_variant("udp")
    env = {RANGE_VARIABLE: "LOCALHOST"}
    assert use_hydro_profiles(env)
    assert env[PROFILES_VARIABLE] == str(PROFILES_FILE) and env[RANGE_VARIABLE] == "LOCALHOST"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not this user's alone" in err and "TMPDIR" in err, err
    assert not list(folder.iterdir())  # nothing written into it


#: a process as ``run_node`` starts one (the hydro profiles for the environment's range), its node NODE
START = textwrap.dedent("""
    import os, signal, sys, time, rclpy
    from hydro_ros.middleware import use_hydro_profiles
    from hydro_ros.executor import LeanExecutor
    from hydro_ros.node import qos
    from std_msgs.msg import Float64MultiArray
    use_hydro_profiles()
    rclpy.init()
    node = rclpy.create_node(NODE)
    ex = LeanExecutor(); ex.add_node(node)
""")

PUBLISHER = START.replace("NODE", '"long_lived_writer"') + textwrap.dedent("""
    pub = node.create_publisher(Float64MultiArray, "transport_probe", qos(10))
    msg = Float64MultiArray(data=[0.0])
    node.create_timer(0.001, lambda: pub.publish(msg))
    print("up", flush=True)
    while True:
        ex.spin_once(0.1)
""")

#: started fresh: prints the seconds from its reader matching the writer to the first message and to
#: the graph naming the writer's node, then kills itself (SIGKILL: no goodbye, as a crash)
SUBSCRIBER = START.replace("NODE", '"restarted_reader"') + textwrap.dedent("""
    got = []
    sub = node.create_subscription(Float64MultiArray, "transport_probe", lambda m: got.append(time.monotonic()),
                                   qos(1))
    matched = named = None
    end = time.monotonic() + 30.0
    while (not got or named is None) and time.monotonic() < end:
        ex.spin_once(0.001)
        if matched is None and sub.get_publisher_count() > 0:
            matched = time.monotonic()
        if named is None and matched is not None and any(
                i.node_name == "long_lived_writer" for i in node.get_publishers_info_by_topic("transport_probe")):
            named = time.monotonic()
    print(f"{got[0] - matched:.4f} {named - matched:.4f}" if got and matched and named else "none", flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_reader_restarted_after_a_kill_hears_the_writer_at_once(tmp_path: Path) -> None:
    env = ros_env(ros_domain())  # localhost discovery, as hydro-stack's
    pub = subprocess.Popen([PYTHON, "-c", PUBLISHER], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                           text=True)
    try:
        assert pub.stdout is not None and pub.stdout.readline().strip() == "up"
        first, named = [], []
        for _ in range(4):  # the first has no killed predecessor; each later one has those before it
            out = subprocess.run([PYTHON, "-c", SUBSCRIBER], env=env, capture_output=True, text=True, timeout=120)
            line = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else "none"
            assert line != "none", (out.stdout, out.stderr[-2000:])
            data_s, named_s = (float(x) for x in line.split())
            first.append(data_s)
            named.append(named_s)
        print(f"matched -> first message {first} s, -> writer named {named} s, load {os.getloadavg()[0]:.1f}")
        # over shared memory both were 1.6-2.8 s after a kill (the writer reopens a dead port once a second); a
        # loaded machine delays them by far less than that
        bound = 0.8 * max(1.0, os.getloadavg()[0] / 2.0)
        assert max(first[1:]) < bound and max(named[1:]) < bound, (first, named)
    finally:
        pub.send_signal(signal.SIGINT)
        try:
            pub.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
