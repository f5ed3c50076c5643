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
import os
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
