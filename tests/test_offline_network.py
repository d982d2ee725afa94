"""An offline run makes no network request at all: no DNS query, no connection to a non-loopback address.

With the default logger (wandb, offline) a run used to resolve wandb's default server name: wandb's
per-``run.log`` telemetry recorder is built from wandb's process-wide settings (online unless the
process-wide ``WANDB_MODE`` says otherwise), not from the offline run's settings, and its exporter probed
``<base_url>/sdk/otel/v1/metrics``. The tiny planning recipe runs here in-process with name resolution and
non-loopback connections made to fail (and recorded), then in a subprocess traced by ``strace -f`` inside
a network namespace that has only loopback (``unshare -n``), which also sees wandb-core's process tree.
"""
import ipaddress
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from brl_recipes.cli import main

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["run", "planning", "domains=[chain]", "epsilon=1e-8"]  # the default logger: wandb, offline


def _is_loopback(host) -> bool:
    if host is None or host == "":
        return True  # getaddrinfo(None, ...): the local (passive) address
    if isinstance(host, bytes):
        host = host.decode()
    host = str(host).strip("[]").lower()
    if host in ("localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"):
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


@pytest.fixture
def blocked_network(monkeypatch):
    """Every non-loopback resolution or connection raises and is recorded in the returned list."""
    attempts = []

    def refuse(what, target):
        attempts.append((what, target))
        raise socket.gaierror(socket.EAI_NONAME, f"network blocked in this test: {what}({target!r})")

    def resolver(name):
        original = getattr(socket, name)

        def resolve(host, *args, **kwargs):
            if not _is_loopback(host):
                refuse(name, host)
            return original(host, *args, **kwargs)

        monkeypatch.setattr(socket, name, resolve)

    for name in ("getaddrinfo", "gethostbyname", "gethostbyname_ex", "gethostbyaddr"):
        resolver(name)

    create_connection = socket.create_connection

    def guarded_create_connection(address, *args, **kwargs):
        if not _is_loopback(address[0]):
            refuse("create_connection", address)
        return create_connection(address, *args, **kwargs)

    monkeypatch.setattr(socket, "create_connection", guarded_create_connection)

    def guard_method(name):
        original = getattr(socket.socket, name)

        def method(self, address, *args, **kwargs):
            unix = getattr(socket, "AF_UNIX", None)
            if self.family != unix and not _is_loopback(address[0]):
                attempts.append((f"socket.{name}", address))
                raise OSError(f"network blocked in this test: socket.{name}({address!r})")
            return original(self, address, *args, **kwargs)

        monkeypatch.setattr(socket.socket, name, method)

    guard_method("connect")
    guard_method("connect_ex")
    return attempts


def _flush_wandb_telemetry():
    """Export what wandb's process-wide telemetry holds now (it would otherwise go at interpreter exit,
    after the test): that export is what reached for the server."""
    try:
        from wandb.analytics.opentelemetry import opentelemetry_proxy
    except ImportError:  # another wandb version: nothing of this kind to flush
        return
    proxy = getattr(opentelemetry_proxy, "_singleton_telemetry_proxy", None)
    for provider in (getattr(proxy, "_meter_provider", None), getattr(proxy, "_logger_provider", None)):
        if provider is not None:
            provider.force_flush()


def test_offline_run_makes_no_network_request_in_process(tmp_path, blocked_network):
    assert main([*ARGS, f"output_dir={tmp_path}"]) == 0
    _flush_wandb_telemetry()
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert (run_dir / "planning.csv").is_file()
    assert list((run_dir / "wandb").glob("offline-run-*")), "the default logger should be wandb offline"
    assert blocked_network == []


_ADDRESS = re.compile(r'sa_family=(AF_INET6?),.*?(?:inet_addr\("([^"]+)"\)|inet_pton\(AF_INET6, "([^"]+)")')


def _non_loopback(trace: str) -> list[str]:
    bad = []
    for line in trace.splitlines():
        m = _ADDRESS.search(line)
        if m and not _is_loopback(m.group(2) or m.group(3)):
            bad.append(line)
    return bad


def test_offline_run_makes_no_network_request_in_its_process_tree(tmp_path):
    """The whole process tree (wandb-core included): traced by strace and/or confined to a network
    namespace with only loopback; the run succeeds and no non-loopback address is ever tried."""
    strace = shutil.which("strace")
    unshare = shutil.which("unshare")
    netns = bool(unshare) and subprocess.run([unshare, "-n", "true"], capture_output=True).returncode == 0
    if strace and subprocess.run([strace, "-o", os.devnull, "true"], capture_output=True).returncode != 0:
        strace = None  # ptrace not permitted here
    if not strace and not netns:
        pytest.skip("neither strace nor a network namespace (unshare -n) is usable here")
    out = tmp_path / "out"
    trace = tmp_path / "trace.txt"
    code = f"import sys; from brl_recipes.cli import main; sys.exit(main({[*ARGS, f'output_dir={out}']!r}))"
    cmd = [sys.executable, "-c", code]
    if strace:
        cmd = [strace, "-f", "-qq", "-e", "trace=connect,sendto,sendmsg,sendmmsg", "-o", str(trace), *cmd]
    if netns:
        cmd = [unshare, "-n", *cmd]
    # its own wandb-core (traced, in the namespace), not one this pytest process may have started
    env = {k: v for k, v in os.environ.items() if k != "WANDB_SERVICE"}
    env["OMP_NUM_THREADS"] = "1"
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    assert (run_dir / "planning.csv").is_file()
    assert list((run_dir / "wandb").glob("offline-run-*"))
    if strace:
        assert _non_loopback(trace.read_text()) == []
