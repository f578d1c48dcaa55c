"""
Message type names from bags and command lines, checked before anything is imported.

A bag's schema names (and ``record --topics TOPIC:TYPE``) are text from a
file or a user: `check_msgtype` takes only ``package/msg/Name`` of ASCII
identifier characters, and `installed_interface` only a package that the
ament index lists among the installed ROS interface packages
(``rosidl_interfaces``) with that message, or, where no index is found, one
of `COMMON_INTERFACES`.  `beam_observer.ros.record_play.message_class`
imports the module only then, and only from that install.  No ROS import
here (docs/recorded.md, "Message types").
"""

import os
from pathlib import Path
import re
import sys

from beam_observer.recorded.errors import BagError, one_line

#: The interface packages of ROS 2 Jazzy's common_interfaces and what they build on:
#: the only ones accepted where no ament index is found.
COMMON_INTERFACES = frozenset({
    'actionlib_msgs', 'builtin_interfaces', 'diagnostic_msgs', 'geometry_msgs', 'nav_msgs',
    'rosgraph_msgs', 'sensor_msgs', 'shape_msgs', 'std_msgs', 'std_srvs', 'stereo_msgs',
    'trajectory_msgs', 'visualization_msgs'})
_MSGTYPE = re.compile(r'([a-z][a-z0-9_]*)/msg/([A-Z][A-Za-z0-9_]*)\Z', re.ASCII)


def check_msgtype(msgtype):
    """
    Return ``(package, Name)`` of ``package/msg/Name``, or raise `BagError` (one line).

    The package is lower case letters, digits and underscores, starting with
    a letter (the ROS package naming rule); the name an identifier starting
    with a capital letter (the rosidl rule).
    """
    match = _MSGTYPE.match(msgtype) if isinstance(msgtype, str) else None
    if match is None:
        raise BagError(f'message type {one_line(repr(msgtype), 80)}: expected package/msg/Name '
                       '(letters, digits, underscores)')
    return match.groups()


def ament_prefixes():
    """Return the ament prefixes: ``AMENT_PREFIX_PATH``, then this Python's (the PyPI wheels)."""
    env = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    return list(dict.fromkeys(env + [sys.prefix]))


def interface_packages(prefixes=None):
    """
    Return ``{package: (prefix, set of message names)}`` of the installed interfaces.

    From the ament index's ``rosidl_interfaces`` resources of every prefix
    (`ament_prefixes`, the first prefix that lists a package wins, as
    ament's lookup does); an empty dict where there is no index.
    """
    found = {}
    for prefix in ament_prefixes() if prefixes is None else prefixes:
        index = Path(prefix, 'share', 'ament_index', 'resource_index', 'rosidl_interfaces')
        try:
            entries = sorted(index.iterdir())
        except OSError:
            continue
        for entry in entries:
            if entry.name in found or not _MSGTYPE.match(f'{entry.name}/msg/X'):
                continue
            try:
                lines = entry.read_text(encoding='utf-8', errors='replace').split('\n')
            except OSError:
                continue
            names = {line[4:].rsplit('.', 1)[0] for line in lines
                     if line.startswith('msg/') and line.endswith(('.msg', '.idl'))}
            found[entry.name] = (prefix, names)
    return found


def installed_interface(msgtype, index=None):
    """
    Return ``(package, Name, prefix)`` of an installed message type, or raise `BagError`.

    `index` is `interface_packages` (read when not given).  Without any
    ament index the package must be one of `COMMON_INTERFACES` (prefix
    ``sys.prefix``).
    """
    pkg, name = check_msgtype(msgtype)
    index = interface_packages() if index is None else index
    if index:
        if pkg not in index or name not in index[pkg][1]:
            raise BagError(f'message type {msgtype}: not among the ROS interfaces installed '
                           'here (the ament index)')
        return pkg, name, index[pkg][0]
    if pkg not in COMMON_INTERFACES:
        raise BagError(f'message type {msgtype}: no ament index here, and {pkg} is not one of '
                       'the common_interfaces packages')
    return pkg, name, sys.prefix
