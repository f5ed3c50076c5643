"""The stack split over two hosts (issue 8, item 10): two network namespaces joined by a veth pair.

Host A runs ``hydro-stack --nodes plant`` (and measures the run), host B ``hydro-stack --nodes
trajectory,controller``. Each namespace has only its loopback and its end of the veth pair, with a
multicast route for DDS discovery, so no traffic can take another interface; FastDDS is held to
UDPv4 (``FASTDDS_BUILTIN_TRANSPORTS``), since its shared-memory transport would bypass the network
between two namespaces of one machine. Lockstep must equal ``hydro-sim`` to the last bit. Skipped,
with the reason, where namespaces cannot be created (no ``ip``, no CAP_NET_ADMIN).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hydro_analysis.sim import simulate
from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env

HYDRO_STACK = str(Path(PYTHON).parent / "hydro-stack")
DURATION = 1.0


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)


class TwoHosts:
    """Namespaces ``a`` and ``b`` joined by a veth pair (10.x.y.1/24 and .2), torn down by :meth:`remove`."""

    def __init__(self) -> None:
        tag = os.getpid() % 100000
        self.ns = {"a": f"hydro-2h-{tag}-a", "b": f"hydro-2h-{tag}-b"}
        self.veth = {"a": f"h2h{tag}a", "b": f"h2h{tag}b"}
        subnet = f"10.231.{tag % 250}"
        self.addr = {"a": f"{subnet}.1", "b": f"{subnet}.2"}
        self.created: list[str] = []

    def create(self) -> str | None:
        """Set the namespaces up; the reason when that is not possible here (nothing is left behind)."""
        if shutil.which("ip") is None:
            return "the ip command (iproute2) is not installed"
        for name in self.ns.values():
            res = _ip("netns", "add", name)
            if res.returncode != 0:
                self.remove()
                return f"cannot create a network namespace ({res.stderr.strip()}); needs CAP_NET_ADMIN"
            self.created.append(name)
        steps = [("link", "add", self.veth["a"], "type", "veth", "peer", "name", self.veth["b"])]
        for side in ("a", "b"):
            ns, dev = self.ns[side], self.veth[side]
            steps += [("link", "set", dev, "netns", ns), ("-n", ns, "addr", "add", f"{self.addr[side]}/24", "dev", dev),
                      ("-n", ns, "link", "set", "lo", "up"), ("-n", ns, "link", "set", dev, "up", "multicast", "on"),
                      ("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)]  # DDS discovery: SPDP multicast
        for step in steps:
            res = _ip(*step)
            if res.returncode != 0:
                self.remove()
                return f"cannot set up the veth pair (ip {' '.join(step)}: {res.stderr.strip()})"
        return None

    def remove(self) -> None:
        for name in self.created:  # deleting a namespace deletes its end of the veth, and so the pair
            _ip("netns", "del", name)
        self.created.clear()

    def interfaces(self, side: str) -> set[str]:
        res = _ip("-n", self.ns[side], "-j", "link", "show")
        return {link["ifname"] for link in json.loads(res.stdout)}

    def traffic(self, side: str) -> tuple[int, int]:
        """Bytes received and sent on this side's veth."""
        res = _ip("-n", self.ns[side], "-j", "-s", "link", "show", "dev", self.veth[side])
        stats = json.loads(res.stdout)[0]["stats64"]
        return int(stats["rx"]["bytes"]), int(stats["tx"]["bytes"])

    def start(self, side: str, out: Path, env: dict[str, str], *args: str) -> subprocess.Popen[str]:
        cmd = ["ip", "netns", "exec", self.ns[side], HYDRO_STACK, "--config", str(CONFIG), "--out", str(out),
               "--mode", "lockstep", "--duration", str(DURATION), "--quiet", *args]
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                stdin=subprocess.DEVNULL)


@pytest.fixture
def hosts() -> Iterator[TwoHosts]:
    h = TwoHosts()
    reason = h.create()
    if reason is not None:
        pytest.skip(f"two-host test skipped: {reason}")
    try:
        yield h
    finally:
        h.remove()


def test_plant_on_one_host_trajectory_and_controller_on_the_other(hosts: TwoHosts, tmp_path: Path) -> None:
    for side in ("a", "b"):
        assert hosts.interfaces(side) == {"lo", hosts.veth[side]}  # no other way out of either host
    env = ros_env(ros_domain(), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    before = hosts.traffic("a")
    procs = {"a": hosts.start("a", tmp_path / "a", env, "--nodes", "plant"),
             "b": hosts.start("b", tmp_path / "b", env, "--nodes", "trajectory,controller")}
    try:
        outputs = {side: p.communicate(timeout=300)[0] for side, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for side, p in procs.items():
        assert p.returncode == 0, (side, outputs[side])
    run_a = json.loads((tmp_path / "a" / "run.json").read_text())
    run_b = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run_a["exit_codes"] == {"plant": 0} and run_b["exit_codes"] == {"trajectory": 0, "controller": 0}
    assert run_a["measured"] and not run_b["measured"] and not (tmp_path / "b" / "metrics.json").exists()
    assert run_b["diagnostics"]["plant"]["state"] == "finished"  # host b followed the plant over the veth
    # lockstep across the two hosts equals hydro-sim to the last bit
    sim = simulate(CONFIG, None, DURATION)
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert json.dumps(metrics, sort_keys=True) == json.dumps(sim.metrics(), sort_keys=True)
    series = np.load(tmp_path / "a" / "timeseries.npz")
    assert series["valid"].all()
    for key in ("position", "velocity", "effort", "reference"):
        assert np.array_equal(series[key], sim.series[key]), key
    # and it went over the veth pair: every sample, reference and command crossed it
    rx, tx = (now - was for now, was in zip(hosts.traffic("a"), before, strict=True))
    samples = round(DURATION * 1000)
    assert rx > samples * 100 and tx > samples * 200, (rx, tx)


def test_nodes_option_selects_a_subset() -> None:
    from hydro_bringup import stack

    assert stack.parse_nodes("trajectory, controller") == ("trajectory", "controller")
    for bad in ("", "plant,robot", ","):
        with pytest.raises(ValueError, match="--nodes"):
            stack.parse_nodes(bad)
    whole = {launch.name: launch for launch in stack.plan(stack.StackOptions(config=CONFIG))}
    part = stack.plan(stack.StackOptions(config=CONFIG, nodes=("plant",)))
    assert [launch.name for launch in part] == ["plant"]
    assert part[0] == whole["plant"]  # the barriers still count the nodes that run on the other host
    proc = subprocess.run([HYDRO_STACK, "--config", str(CONFIG), "--out", "unused", "--nodes", "plant,robot"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "--nodes 'plant,robot'" in proc.stderr
