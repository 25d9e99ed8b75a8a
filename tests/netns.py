"""Two network namespaces joined by a veth pair, and a partition or packet loss between them (nftables).

A partitioned robot is not a dead one: its process lives on with its DDS state and comes
back. Fast DDS discovers across network namespaces here (docs: DESIGN.md section 4) and
``tc netem`` is not available, so a partition is an nftables table in the agent's
namespace that drops everything in and out of its veth, and the heal deletes that table.

/dev/shm is shared across network namespaces, so Fast DDS's shared-memory transport could
bypass the cut. Fast DDS 2.14 uses it only between participants of one host, and tells hosts
apart by a hash of the host name and the IPv4 addresses (``utils/Host.hpp``), which differ
between namespaces: measured once, the cut held for an agent with the packaged SHM profile too.
The agent behind the partition still runs without SHM (``udp_only_profile``), so the test
does not rest on that detail of one Fast DDS version.

Run as a script, ``python netns.py NS MODULE ARGS...`` enters namespace NS and execs
``python -m MODULE ARGS...`` there (``python MODULE ...`` for a .py file), in the same pid, so
``fednpg.launch.Federation`` starts, logs and tears down nodes inside a namespace as it does
outside one.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from msgs_adapter.dds_env import profile_path

PREFIX = "fnpg"
SUBNET = "10.77.0"  # private to the pair: the veths live only inside their two namespaces
MULTICAST = "224.0.0.0/4"  # SPDP announcements: without this route discovery never starts
TABLE = "fnpg_partition"
_OURS = re.compile(rf"^{PREFIX}_(srv|ag)_(\d+)$")


def unavailable() -> str | None:
    """Why namespaces cannot be made here (a skip reason), or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    missing = [tool for tool in ("ip", "nft") if shutil.which(tool) is None]
    return f"missing {', '.join(missing)} (apt-get install iproute2 nftables)" if missing else None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def in_ns(ns: str, *cmd: str, stdin: str | None = None) -> str:
    """Run ``cmd`` inside namespace ``ns`` and return its output; a failure is one line with
    the command's stderr."""
    done = subprocess.run(["ip", "netns", "exec", ns, *cmd], input=stdin, capture_output=True, text=True)
    if done.returncode:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise RuntimeError(f"in {ns}: {' '.join(cmd)}: {last}")
    return done.stdout


def remove_stale() -> list[str]:
    """Delete the namespaces of an earlier run that died before its cleanup (its pid is gone),
    after SIGKILLing by pid whatever still runs in them; returns their names."""
    removed = []
    for line in _ip("netns", "list").stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _OURS.match(name)
        if not m or _alive(int(m.group(2))):
            continue
        for pid in _ip("netns", "pids", name, check=False).stdout.split():
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
        _ip("netns", "delete", name, check=False)
        removed.append(name)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True  # PermissionError too: it exists


class NetnsPair:
    """``server_ns`` (the server and the agents that stay connected) and ``agent_ns`` (the
    agent to cut off), joined by a veth pair, named after ``tag`` (default: this pid) so
    that concurrent runs do not collide and ``remove_stale`` can tell a dead run's pair.

    A context manager: the namespaces, and with them the veths and the nftables table,
    are gone after ``with``, whatever happened inside.
    """

    def __init__(self, tag: int | None = None):
        tag = os.getpid() if tag is None else tag
        self.server_ns, self.agent_ns = f"{PREFIX}_srv_{tag}", f"{PREFIX}_ag_{tag}"
        self.server_if, self.agent_if = f"{PREFIX}s{tag}", f"{PREFIX}a{tag}"  # at most 15 characters
        self.filtered = False

    def __enter__(self) -> "NetnsPair":
        remove_stale()
        try:
            for ns in (self.server_ns, self.agent_ns):
                _ip("netns", "add", ns)
            _ip("link", "add", self.server_if, "netns", self.server_ns, "type", "veth",
                "peer", "name", self.agent_if, "netns", self.agent_ns)
            for ns, dev, host in ((self.server_ns, self.server_if, 1), (self.agent_ns, self.agent_if, 2)):
                in_ns(ns, "ip", "link", "set", "lo", "up")
                in_ns(ns, "ip", "addr", "add", f"{SUBNET}.{host}/24", "dev", dev)
                in_ns(ns, "ip", "link", "set", dev, "up")
                in_ns(ns, "ip", "route", "add", MULTICAST, "dev", dev)
        except (subprocess.CalledProcessError, RuntimeError) as err:
            self.close()
            detail = err.stderr.strip() if isinstance(err, subprocess.CalledProcessError) else str(err)
            raise RuntimeError(f"cannot set up namespaces {self.server_ns}/{self.agent_ns}: {detail}") from None
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Delete both namespaces (a veth dies with its namespace, a table with its namespace)."""
        for ns in (self.server_ns, self.agent_ns):
            _ip("netns", "delete", ns, check=False)

    def partition(self) -> None:
        """Drop every packet in and out of the agent's veth (unicast and multicast alike)."""
        self._filter("")

    def lossy(self, percent: int) -> None:
        """Drop a random ``percent``% of the packets in and out of the agent's veth, each on its
        own draw (nftables ``numgen random``: ``tc netem`` is not available here)."""
        if not 0 < percent < 100:
            raise ValueError(f"loss must be 1..99 percent, got {percent}")
        self._filter(f"numgen random mod 100 < {percent} ")

    def _filter(self, match: str) -> None:
        """The table that drops the agent veth's packets ``match`` selects (all, if empty)."""
        rules = (f"table inet {TABLE} {{\n"
                 f"  chain in {{ type filter hook input priority 0; iifname {self.agent_if} {match}counter drop; }}\n"
                 f"  chain out {{ type filter hook output priority 0; oifname {self.agent_if} {match}counter drop; }}\n"
                 f"}}\n")
        in_ns(self.agent_ns, "nft", "-f", "-", stdin=rules)
        self.filtered = True

    def heal(self) -> None:
        in_ns(self.agent_ns, "nft", "delete", "table", "inet", TABLE)
        self.filtered = False

    def dropped(self) -> int:
        """Packets the partition's (or the loss's) rules have dropped so far (0 when healed)."""
        if not self.filtered:
            return 0
        out = in_ns(self.agent_ns, "nft", "list", "table", "inet", TABLE)
        return sum(int(n) for n in re.findall(r"packets (\d+)", out))


def udp_only_profile(dest: Path) -> Path:
    """The packaged large-message profile without its SHM transport, written to ``dest``:
    the same writer and reader settings, but every sample goes through the network stack."""
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    ET.register_namespace("", ns["d"])
    tree = ET.parse(profile_path())
    root = tree.getroot()
    descriptors = root.find("d:profiles/d:transport_descriptors", ns)
    shm = [t for t in descriptors.findall("d:transport_descriptor", ns) if t.findtext("d:type", namespaces=ns) == "SHM"]
    for t in shm:
        descriptors.remove(t)
        shm_id = t.findtext("d:transport_id", namespaces=ns)
        for users in root.iter(f"{{{ns['d']}}}userTransports"):
            for ref in [r for r in users if r.text == shm_id]:
                users.remove(ref)
    if not shm:
        raise RuntimeError(f"{profile_path()} has no SHM transport to take out")
    tree.write(dest, xml_declaration=True, encoding="UTF-8")
    return dest


def main(argv: list[str]) -> None:
    """``NS MODULE ARGS...``: exec ``python -m MODULE ARGS...`` (or ``python MODULE.py``) inside NS."""
    if len(argv) < 2:
        sys.exit("usage: netns.py NAMESPACE MODULE|SCRIPT.py [ARGS...]")
    ns, module, *rest = argv
    run = [module] if module.endswith(".py") else ["-m", module]
    os.execvp("ip", ["ip", "netns", "exec", ns, sys.executable, *run, *rest])


if __name__ == "__main__":
    main(sys.argv[1:])
