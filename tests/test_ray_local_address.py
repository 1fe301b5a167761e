"""The local Ray instance the study starts (no ``RAY_ADDRESS``) starts no dashboard and listens on 127.0.0.1 only.

The options the executor passes to ``ray.init`` are checked as built (:func:`study.ray_executor.local_instance`);
they cannot carry the address alone, because ``ray.init`` replaces a loopback ``_node_ip_address`` with the
machine's routable address. So the instance is also started the way the executor starts it and every TCP socket
that its processes (this driver and all its descendants: the GCS, the raylet, workers and agents) listen on is
read from ``/proc``: each must be bound to the loopback interface.
"""

from __future__ import annotations

import copy
import ipaddress
import os
import socket
from pathlib import Path

import ray

from study.ray_executor import RayExecutor, local_instance

LISTEN = "0A"  # TCP state LISTEN in /proc/net/tcp*


def is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    mapped = getattr(ip, "ipv4_mapped", None)
    return (mapped or ip).is_loopback


def test_local_instance_options():
    opts = local_instance(2)
    assert opts["address"] == "local" and opts["num_cpus"] == 2 and opts["num_gpus"] == 0
    assert opts["include_dashboard"] is False
    for key in ("dashboard_host", "_node_ip_address", "node_ip_address"):
        if key in opts:
            assert is_loopback(opts[key]), (key, opts[key])


def descendants(root: int) -> set[int]:
    """``root`` and every process below it, from the parent pids in ``/proc/<pid>/stat``."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        ppid = int(text.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(stat.parent.name))
    found, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid not in found:
            found.add(pid)
            todo += children.get(pid, [])
    return found


def socket_inodes(pids: set[int]) -> dict[str, int]:
    """Socket inode -> the pid holding it, over the open files of ``pids``."""
    inodes = {}
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes[target[8:-1]] = pid
    return inodes


def decode(hex_address: str) -> str:
    """An address of ``/proc/net/tcp`` or ``tcp6`` (32-bit words in host order) as text."""
    raw = bytes.fromhex(hex_address)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return socket.inet_ntop(socket.AF_INET if len(raw) == 4 else socket.AF_INET6, words)


def listening(pids: set[int]) -> list[tuple[int, str, int]]:
    """(pid, local address, port) of every listening TCP socket that one of ``pids`` holds."""
    inodes = socket_inodes(pids)
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state == LISTEN and inode in inodes:
                address, port = local.split(":")
                out.append((inodes[inode], decode(address), int(port, 16)))
    return out


def test_the_local_instance_listens_on_loopback_only(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert not ray.is_initialized(), "another test left a Ray connection open"
    calls = []
    real_init = ray.init

    def recording_init(*args, **kwargs):  # passes every call through to Ray, only keeps its arguments
        calls.append(copy.deepcopy(kwargs))  # as given: ray.init adds to _system_config in place
        return real_init(*args, **kwargs)

    monkeypatch.setattr(ray, "init", recording_init)
    executor = RayExecutor(local_cpus=1, address=None)
    assert executor._connect() is True
    try:

        def worker_pid() -> int:
            return os.getpid()

        # a task, so that a worker and its agents are up too
        assert ray.get(ray.remote(num_cpus=1)(worker_pid).remote()) != os.getpid()
        node_ip = ray.util.get_node_ip_address()
        sockets = listening(descendants(os.getpid()))
    finally:
        ray.shutdown()
    assert calls == [local_instance(1, executor.object_store_mb, gpus=False)]
    assert len({pid for pid, _, _ in sockets}) >= 3, sockets  # the driver, the GCS and the raylet at least
    exposed = sorted((pid, address, port) for pid, address, port in sockets if not is_loopback(address))
    assert is_loopback(node_ip) and not exposed, (
        f"the local Ray instance has node address {node_ip} and listens beyond 127.0.0.1: {exposed}"
    )
