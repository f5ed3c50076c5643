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
import hashlib
import os
import sys
import tempfile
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
#: How far ROS 2 discovery reaches (rcl): LOCALHOST, SUBNET (the default), OFF, SYSTEM_DEFAULT.
RANGE_VARIABLE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
#: Blocks at least this large [bytes] get their own mapping (no loop message comes near it).
MMAP_THRESHOLD = 1 << 20
SHM_DIR = Path("/dev/shm")
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


#: UDP on every interface (discovery by multicast, as Fast DDS's default), without shared memory
_UDP = """
        <userTransports>
          <transport_id>hydro_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>"""
#: UDP on the loopback interface only, discovery by unicast to the ports of 32 participant ids there
#: (what rmw_fastrtps sets up for ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, without shared memory)
_LOOPBACK = _UDP + """
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>"""


def _udp_descriptor(extra: str = "") -> str:
    """The ``hydro_udp`` transport descriptor, with ``extra`` elements inside it."""
    return f"""
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>hydro_udp</transport_id>
        <type>UDPv4</type>{extra}
      </transport_descriptor>
    </transport_descriptors>"""


def use_hydro_profiles(env: MutableMapping[str, str] | None = None) -> bool:
    """Point Fast DDS at the hydro profiles; False if the user named a profiles file of their own
    (``FASTRTPS_DEFAULT_PROFILES_FILE`` or ``FASTDDS_DEFAULT_PROFILES_FILE``), which is left alone.
    Child processes started with ``env`` inherit the choice.

    The participants talk over UDP only, never Fast DDS's shared memory: a surviving peer of a killed
    process keeps writing into the dead process's shared-memory port, so a node restarted in its
    place got no data, and had its publishers named by the graph, only 1.6-2.8 s after it matched
    (10-80 ms over UDP; docs/safety.md "Restarts and the transport"). ``ROS_AUTOMATIC_DISCOVERY_RANGE``
    keeps its meaning: ``LOCALHOST`` gets the loopback interface only, set up in the profiles (the
    variable becomes ``SYSTEM_DEFAULT``: rmw_fastrtps would add shared memory for ``LOCALHOST``);
    ``SUBNET`` or unset, UDP on every interface; ``OFF`` and ``SYSTEM_DEFAULT``, the profiles as they
    are (Fast DDS's built-in transports)."""
    env = os.environ if env is None else env
    current = env.get(PROFILES_VARIABLE)
    if current or env.get("FASTDDS_DEFAULT_PROFILES_FILE"):
        return current is not None and is_hydro_profiles(Path(current))
    scope = env.get(RANGE_VARIABLE, "").strip().upper()
    try:
        if scope == "LOCALHOST":
            env[PROFILES_VARIABLE] = str(profiles_variant("loopback"))
            env[RANGE_VARIABLE] = "SYSTEM_DEFAULT"
        elif scope in ("", "SUBNET"):
            env[PROFILES_VARIABLE] = str(profiles_variant("udp"))
        else:
            env[PROFILES_VARIABLE] = str(PROFILES_FILE)
    except OSError as exc:  # the variants' folder not this user's, or not writable: the base profiles
        sys.stderr.write(f"hydro: warning: the UDP profiles could not be written ({exc}); Fast DDS keeps its "
                         "shared memory, over which a restarted node hears its peers only after seconds "
                         "(docs/safety.md); set TMPDIR to a folder of your own\n")
        env[PROFILES_VARIABLE] = str(PROFILES_FILE)
    env[USE_XML_VARIABLE] = "1"
    return True


def variants_folder() -> Path:
    """Where this user's transport variants of the hydro profiles are written."""
    return Path(tempfile.gettempdir()) / f"hydro-fastdds-{os.getuid()}"


def is_hydro_profiles(path: Path) -> bool:
    """Whether ``path`` is the hydro profiles file or one of its transport variants."""
    return path == PROFILES_FILE or (path.parent == variants_folder() and path.name.startswith("profiles-"))


def profiles_variant(transport: str, folder: Path | None = None) -> Path:
    """The hydro profiles with the participant's transports set (``loopback`` or ``udp``), written to
    ``folder`` (by default :func:`variants_folder`) once per content.

    Raises:
        ValueError: ``transport`` is neither.
    """
    if transport not in ("loopback", "udp"):
        raise ValueError(f"no transport variant {transport!r}: loopback or udp")
    rtps, descriptor = (_LOOPBACK, _udp_descriptor("""
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>""")) if transport == "loopback" else (
        _UDP, _udp_descriptor())
    base = PROFILES_FILE.read_text()
    head = '<participant profile_name="hydro participant" is_default_profile="true">\n      <rtps>\n        <builtin>'
    if head not in base:
        raise ValueError(f"{PROFILES_FILE} has no default participant whose rtps starts with builtin")
    text = base.replace("<profiles>", "<profiles>" + descriptor, 1).replace(
        head, head.removesuffix("\n        <builtin>") + rtps, 1)
    folder = folder or variants_folder()
    path = folder / f"profiles-{hashlib.sha256(text.encode()).hexdigest()[:12]}-{transport}.xml"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    owner = folder.stat()
    if owner.st_uid != os.getuid() or owner.st_mode & 0o022:
        # another user's folder: it could swap the file this process's middleware reads
        raise PermissionError(f"{folder} is not this user's alone (owner uid {owner.st_uid}, "
                              f"mode {owner.st_mode & 0o777:o})")
    if not path.exists():
        scratch = folder / f".{path.name}.{os.getpid()}"
        scratch.write_text(text)
        scratch.replace(path)  # whole or not at all, for a process starting beside
    return path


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
