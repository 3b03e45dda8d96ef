"""Link emulation for multi-host tests: namespaces as hosts, impaired links between them.

Public API: `two_hosts`, `three_hosts` (context managers yielding a `Network`), `Impairment`,
`UdpImpairProxy` (loopback fallback without root), `netem_available`, `can_use_netns`.
See deploy/README.md ("Link emulation") for the model and its limits.
"""

from teleop.netem.impairment import Impairment, Scheduler
from teleop.netem.links import netem_available
from teleop.netem.netns import Host, NetnsError, can_use_netns
from teleop.netem.proxy import UdpImpairProxy
from teleop.netem.topology import Network, three_hosts, two_hosts

__all__ = [
    "Host",
    "Impairment",
    "Network",
    "NetnsError",
    "Scheduler",
    "UdpImpairProxy",
    "can_use_netns",
    "netem_available",
    "three_hosts",
    "two_hosts",
]
