"""What a process keeps of the messages it received: nothing, once they are taken.

Two things kept the memory of a flood (20 messages of 8 MiB on each topic a node subscribes to;
measured with ``/proc/PID/status`` VmRSS, docs/safety.md "Message size"):

- rmw_fastrtps gives every reader a pool of sample buffers that grows each buffer to the largest
  sample it ever held and never shrinks (history memory policy ``PREALLOCATED_WITH_REALLOC``): a
  keep-last-10 ``joint_states`` reader kept 10 buffers of 8 MiB (+88.5 MB for the rest of the
  process). The hydro processes' readers use ``DYNAMIC`` instead (``fastdds_profiles.xml``, next to
  this module): each received sample gets a buffer, freed once the node has taken it.
- glibc then had the freed buffers on its heaps (its mmap threshold rises to the largest block
  freed, so later big blocks come from the heaps, which it seldom gives back): +57 MB plant,
  +169 MB controller. A fixed mmap threshold (:data:`MMAP_THRESHOLD`) puts every block that large
  in its own mapping, returned to the system when freed: +0.5 MB each.

The nodes also drop an oversized message before decoding it (the codecs' size bound, hydro_ros.cdr).
:func:`bound_received_memory` is called at the start of every hydro executable that subscribes.
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import socket
from collections.abc import MutableMapping
from pathlib import Path

from hydro_common.errors import ConfigError

#: The highest ``ROS_DOMAIN_ID`` Fast DDS's default ports allow (7400 + 250 * id + offsets <= 65535).
MAX_DOMAIN_ID = 232

#: The Fast DDS profiles of the hydro processes.
PROFILES_FILE = Path(__file__).with_name("fastdds_profiles.xml")
#: Fast DDS 2.x reads its default profiles from the file this variable names.
PROFILES_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: rmw_fastrtps takes the history memory policy from the profiles only with this variable at 1.
USE_XML_VARIABLE = "RMW_FASTRTPS_USE_QOS_FROM_XML"
#: Blocks at least this large [bytes] get their own mapping (no loop message comes near it).
MMAP_THRESHOLD = 1 << 20
#: Fast DDS's default ports (RTPS 9.6.1.1): PB + DG * domain + offset + PG * participant id
PORT_BASE, DOMAIN_GAIN, ID_GAIN, METATRAFFIC_UNICAST, USER_UNICAST = 7400, 250, 2, 10, 11
#: participant ids a localhost participant's discovery reaches (rmw_fastrtps: maxInitialPeersRange 32)
PARTICIPANT_IDS = 32
#: ids kept for Fast DDS to choose from: fewer fresh ones than this and no id is skipped
MIN_FRESH_IDS = 4
SHM_DIR = Path("/dev/shm")
#: set to 1 to have a process skip the participant ids killed processes left (:class:`DeadParticipantIds`)
FRESH_ID_VARIABLE = "HYDRO_FRESH_PARTICIPANT_ID"
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


def use_hydro_profiles(env: MutableMapping[str, str] | None = None) -> bool:
    """Point Fast DDS at the hydro profiles; False if the user named a profiles file of their own
    (``FASTRTPS_DEFAULT_PROFILES_FILE`` or ``FASTDDS_DEFAULT_PROFILES_FILE``), which is left alone.
    Child processes started with ``env`` inherit the choice."""
    env = os.environ if env is None else env
    if env.get(PROFILES_VARIABLE) or env.get("FASTDDS_DEFAULT_PROFILES_FILE"):
        return env.get(PROFILES_VARIABLE) == str(PROFILES_FILE)
    env[PROFILES_VARIABLE] = str(PROFILES_FILE)
    env[USE_XML_VARIABLE] = "1"
    return True


def fix_mmap_threshold(threshold: int = MMAP_THRESHOLD) -> bool:
    """glibc: blocks of ``threshold`` bytes or more in their own mappings, from now on (mallopt);
    False where the C library has no ``mallopt`` (not glibc)."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, threshold))


def bound_received_memory() -> None:
    """The hydro reader profiles and the fixed mmap threshold (see the module docstring).

    Call it at a process's start, before its first ``rclpy.init``: Fast DDS reads its profiles file
    once per process, and ``RMW_FASTRTPS_USE_QOS_FROM_XML`` set after that would leave the entities
    with Fast DDS's library defaults (readers ``PREALLOCATED``, which refuse any sample larger than
    their first estimate). So the executables call it (``run_node``, the recorder, ``hydro-stack``'s
    ``main``), never a library function that tests call in-process."""
    use_hydro_profiles()
    fix_mmap_threshold()


def check_domain_id(env: MutableMapping[str, str] | None = None) -> None:
    """Raise :class:`~hydro_common.errors.ConfigError` naming ``ROS_DOMAIN_ID`` when it is set to
    anything but an integer 0..232: Fast DDS would otherwise fail deep in its start-up with several
    lines of port arithmetic ("Calculated port number is too high") and no node would come up."""
    value = (os.environ if env is None else env).get("ROS_DOMAIN_ID", "").strip()
    if not value:
        return
    if not (value.isascii() and value.isdecimal()) or int(value) > MAX_DOMAIN_ID:
        raise ConfigError("ROS_DOMAIN_ID", f"{value!r} is not a domain id: an integer from 0 to {MAX_DOMAIN_ID} "
                          "(the range Fast DDS's ports allow)")


def dead_participant_ids(domain_id: int, shm_dir: Path = SHM_DIR) -> list[int]:
    """The participant ids of ``domain_id`` whose shared-memory port a killed process left behind.

    Fast DDS's shared-memory transport gives each participant a port, ``fastrtps_port<N>`` in
    ``shm_dir`` with N its user unicast port, whose listener holds an exclusive ``flock`` on
    ``fastrtps_port<N>_el`` while it lives. A process killed without a goodbye (SIGKILL, a crash)
    leaves the port behind, unlocked."""
    dead = []
    for pid in range(PARTICIPANT_IDS):
        port = PORT_BASE + DOMAIN_GAIN * domain_id + USER_UNICAST + ID_GAIN * pid
        if not (shm_dir / f"fastrtps_port{port}").exists():
            continue
        # a port without its listener's lock file has no listener; a held lock, a live one
        if lock_is_free(shm_dir / f"fastrtps_port{port}_el") is not False:
            dead.append(pid)
    return dead


def lock_is_free(lock: Path) -> bool | None:
    """Whether nobody holds an ``flock`` on ``lock`` (a Fast DDS shared-memory lock file, held
    exclusively by its owner while it lives); ``None`` if the file is missing or cannot be read."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


class DeadParticipantIds:
    """Holds the ids a killed process left in this process's domain until :meth:`release`, so that
    the participant this process creates meanwhile (``rclpy.init`` and its first node) gets an id
    no peer has seen die; :attr:`skipped` lists them.

    Why: a surviving peer keeps its shared-memory handle to the dead process's port. A new process
    given the same id (Fast DDS takes the lowest id whose ports are free) opens that port afresh,
    and the peer's writers go on writing into the old one until their transport's health check
    reopens it: a restarted plant got its first command 1.4-3.4 s after its reader had matched the
    controller's writer, where one started with another id got it in 10 ms (docs/safety.md,
    "Restarts"). So each dead id's two unicast ports are bound here (UDP, no address reuse: Fast
    DDS moves on to the next id) and its shared-memory port's listener lock is taken (the
    shared-memory transport then opens the next port). Nothing is skipped where the user's own
    profiles file is in use (its ports may differ), or where fewer than :data:`MIN_FRESH_IDS` ids
    would be left.

    Opt-in (``HYDRO_FRESH_PARTICIPANT_ID=1`` in the environment): in one of three fresh-clone test
    runs with it always on, a trajectory node died of a segmentation fault inside the C library
    (a write to an unmapped page, as a futex on a shared-memory mapping would) during a lockstep run,
    the only such fault in the machine's log; the cause is not found (docs/safety.md)."""

    def __init__(self, env: MutableMapping[str, str] | None = None, shm_dir: Path = SHM_DIR) -> None:
        env = os.environ if env is None else env
        value = env.get("ROS_DOMAIN_ID", "").strip()
        domain = int(value) if value.isascii() and value.isdecimal() else 0
        self._sockets: list[socket.socket] = []
        self._locks: list[int] = []  # file descriptors holding a flock
        self.skipped: list[int] = []
        if env.get(PROFILES_VARIABLE) != str(PROFILES_FILE) or env.get(FRESH_ID_VARIABLE) != "1":
            return
        dead = dead_participant_ids(domain, shm_dir)
        if PARTICIPANT_IDS - len(dead) < MIN_FRESH_IDS:
            return
        for pid in dead:
            ports = [PORT_BASE + DOMAIN_GAIN * domain + offset + ID_GAIN * pid
                     for offset in (METATRAFFIC_UNICAST, USER_UNICAST)]
            try:
                for port in ports:
                    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    self._sockets.append(sock)
                    sock.bind(("0.0.0.0", port))
                lock = os.open(shm_dir / f"fastrtps_port{ports[1]}_el", os.O_RDONLY)
                self._locks.append(lock)
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # taken after all (a process starting now): Fast DDS passes it by anyway
            self.skipped.append(pid)

    def release(self) -> None:
        """Let the ids go (the participant has its own by now); safe to call twice."""
        for sock in self._sockets:
            sock.close()
        for lock in self._locks:
            os.close(lock)  # and with it the flock
        self._sockets, self._locks = [], []
