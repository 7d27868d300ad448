"""Access control on the router, as documented in deploy/zenoh/README.md ("Access control"):
``groundstation router`` with deploy/zenoh/router-acl.json5 (mutual TLS, zenoh's
``access_control`` with default deny, subjects by the common name of the client
certificate) on ``tls/127.0.0.1:PORT``, and real zenoh client sessions with certificates of
one lab CA generated here (deploy/zenoh/client-tls.json5 with its mutual-TLS lines on and
each client's own certificate).

Must show: an observer (CN ``mambo-observer``) receives the station's and the drone's
telemetry, cannot forge telemetry and cannot put commands; a client with another valid,
CA-signed certificate (CN ``mallory``) gets a session but receives nothing on the telemetry
keys (nor on ``mambo/**``), and its puts on ``cmd`` and ``mocap`` never reach the drone's and
the station's subscribers, while the same puts by the station and the drone do; an operator
(CN ``mambo-operator``) gets the station's ``ctl`` reply, the stranger does not; a client
without a certificate is refused; the README's OpenSSL commands for client certificates
make certificates the ACL goes by. The soak case runs the real programs behind the same
router: the station and the emulator with the core certificates, the CLI's ``status`` and
``telemetry`` with the operator's (answered) and with the stranger's (nothing). "Never" is checked against a sentinel: an allowed sample
sent after the denied ones arrives first, then 0.5 s more. Loopback, free ports, bounded
time.
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from test_zenoh_router import PY, ROOT, Proc, env_for, gs, start_router, station_toml  # noqa: E402
from test_zenoh_tls import DEPLOY, deployed, issue, make_ca, refused  # noqa: E402

from protocol.zenoh_transport import free_tcp_port, open_session

pytestmark = pytest.mark.timeout(120)
ROLES = ("mambo-station", "mambo-drone", "mambo-observer", "mambo-operator", "mallory")
TEL_DRONE, TEL_STATION = "mambo/1/telemetry/drone", "mambo/1/telemetry/station"
CMD, MOCAP, CTL = "mambo/1/cmd", "mambo/1/mocap", "mambo/1/ctl"


def client_conf(tls_dir: Path, out: Path, cn: str) -> Path:
    """client-tls.json5 with mutual TLS on and the certificate of ``cn``."""
    p = deployed("client-tls.json5", tls_dir, out, mtls=True)
    text = p.read_text()
    assert f"{tls_dir}/client.crt" in text and f"{tls_dir}/client.key" in text
    p.write_text(text.replace(f"{tls_dir}/client.", f"{tls_dir}/{cn}."))
    return p


def wait_for(cond: Callable[[], bool], timeout: float, poke: Callable[[], None] | None = None) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if poke is not None:
            poke()
        if cond():
            return True
        time.sleep(0.05)
    return cond()


class Inbox:
    """A subscriber's received (key, payload) pairs."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(
            key, lambda s: self.got.append((str(s.key_expr), s.payload.to_bytes())))

    def has(self, payload: bytes) -> bool:
        return any(p == payload for _, p in list(self.got))

    def payloads(self) -> set[bytes]:
        return {p for _, p in list(self.got)}


@pytest.fixture(scope="module")
def acl(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The router with router-acl.json5 and one open client session per role."""
    tmp = tmp_path_factory.mktemp("acl")
    d = tmp / "tls"
    ca = make_ca(d, "mambo lab CA")
    issue(ca, d, "router", server=True)
    issue(ca, d, "client", server=False)  # the file's default name, for the no-cert check
    for cn in ROLES:
        issue(ca, d, cn, server=False)
    conf = deployed("router-acl.json5", d, tmp / "router-acl.json5")
    router, ep = start_router(env_for(tmp), "--config", str(conf), proto="tls")
    procs: list[Proc] = [router]
    sessions: dict[str, zenoh.Session] = {}
    try:
        for cn in ROLES:
            sessions[cn] = open_session(connect=[ep], mode="client",
                                        config_file=client_conf(d, tmp / f"{cn}.json5", cn))
        yield {"tmp": tmp, "dir": d, "ep": ep, "s": sessions, "router": router}
    finally:
        for s in sessions.values():
            s.close()
        for p in procs:
            p.stop()


def test_observer_reads_telemetry_stranger_reads_nothing(acl: dict[str, Any]) -> None:
    s = acl["s"]
    obs = Inbox(s["mambo-observer"], "mambo/1/telemetry/**")
    mal = Inbox(s["mallory"], "mambo/1/telemetry/**")
    mal_all = Inbox(s["mallory"], "mambo/**")
    # the observer's own forgery on a telemetry key must not reach the station's subscriber
    station_in = Inbox(s["mambo-station"], TEL_DRONE)
    n = [0]

    def publish() -> None:
        n[0] += 1
        s["mambo-drone"].put(TEL_DRONE, b"drone %d" % n[0])
        s["mambo-station"].put(TEL_STATION, b"station %d" % n[0])

    assert wait_for(lambda: any(p.startswith(b"drone") for p in obs.payloads())
                    and any(p.startswith(b"station") for p in obs.payloads()), 15, publish), \
        ("observer got no telemetry", obs.got, acl["router"].text())
    keys = {k for k, _ in obs.got}
    assert keys == {TEL_DRONE, TEL_STATION}
    for _ in range(20):
        s["mambo-observer"].put(TEL_DRONE, b"forged by observer")
        s["mallory"].put(TEL_DRONE, b"forged by mallory")
        publish()
        time.sleep(0.02)
    sentinel = b"sentinel"
    assert wait_for(lambda: obs.has(sentinel) and station_in.has(sentinel), 10,
                    lambda: s["mambo-drone"].put(TEL_DRONE, sentinel))
    time.sleep(0.5)
    # (a session delivers its own puts to its own subscribers, inside the process)
    assert mal.payloads() <= {b"forged by mallory"}, sorted(mal.payloads())[:3]
    assert mal_all.payloads() <= {b"forged by mallory"}, sorted(mal_all.payloads())[:3]
    assert b"forged by observer" not in station_in.payloads()
    assert b"forged by mallory" not in station_in.payloads()
    assert b"forged by mallory" not in obs.payloads()
    for i in (obs, mal, mal_all, station_in):
        i.sub.undeclare()


def test_strangers_puts_on_cmd_and_mocap_never_arrive(acl: dict[str, Any]) -> None:
    s = acl["s"]
    drone_cmd = Inbox(s["mambo-drone"], CMD)
    station_mocap = Inbox(s["mambo-station"], MOCAP)
    # the subscribers work: the station's command and the mocap source's frame arrive
    assert wait_for(lambda: drone_cmd.has(b"cmd ok") and station_mocap.has(b"mocap ok"), 15,
                    lambda: (s["mambo-station"].put(CMD, b"cmd ok"),
                             s["mambo-drone"].put(MOCAP, b"mocap ok")) and None)
    for _ in range(50):
        for cn in ("mallory", "mambo-observer", "mambo-operator"):
            s[cn].put(CMD, f"cmd by {cn}".encode())
            s[cn].put(MOCAP, f"mocap by {cn}".encode())
        time.sleep(0.01)
    assert wait_for(lambda: drone_cmd.has(b"cmd sentinel") and station_mocap.has(b"mocap sentinel"),
                    10, lambda: (s["mambo-station"].put(CMD, b"cmd sentinel"),
                                 s["mambo-drone"].put(MOCAP, b"mocap sentinel")) and None)
    time.sleep(0.5)
    assert drone_cmd.payloads() <= {b"cmd ok", b"cmd sentinel"}, drone_cmd.payloads()
    assert station_mocap.payloads() <= {b"mocap ok", b"mocap sentinel"}, station_mocap.payloads()
    # nor does the stranger see the commands or the mocap of the others
    mal = Inbox(s["mallory"], "mambo/1/*")
    time.sleep(0.3)
    for _ in range(5):
        s["mambo-station"].put(CMD, b"cmd late")
        s["mambo-drone"].put(MOCAP, b"mocap late")
    assert wait_for(lambda: drone_cmd.has(b"cmd late") and station_mocap.has(b"mocap late"), 10)
    time.sleep(0.5)
    assert mal.got == []
    for i in (drone_cmd, station_mocap, mal):
        i.sub.undeclare()


def test_operator_queries_stranger_does_not(acl: dict[str, Any]) -> None:
    s = acl["s"]
    asked: list[str] = []

    def answer(q: zenoh.Query) -> None:
        asked.append(str(q.payload.to_bytes() if q.payload is not None else b""))
        q.reply(CTL, b"status ok")

    qbl = s["mambo-station"].declare_queryable(CTL, answer)
    try:
        def ask(cn: str) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in s[cn].get(CTL, payload=cn.encode(), timeout=2.0)
                    if r.ok is not None]

        assert wait_for(lambda: ask("mambo-operator") == [b"status ok"], 15)
        for cn in ("mallory", "mambo-observer"):
            assert ask(cn) == []
        assert not any("mallory" in a or "observer" in a for a in asked), asked
    finally:
        qbl.undeclare()


def test_without_a_certificate_refused(acl: dict[str, Any]) -> None:
    no_cert = deployed("client-tls.json5", acl["dir"], acl["tmp"] / "nocert.json5")
    assert refused(acl["ep"], no_cert)


def test_liveliness_seen_by_observers_not_declared_by_them(acl: dict[str, Any]) -> None:
    """``groundstation telemetry``'s "who is alive" (a liveliness query on mambo/*/alive/*):
    observers see the station's token; strangers see none; neither can declare one."""
    s = acl["s"]

    def alive(cn: str) -> set[str]:
        return {str(r.ok.key_expr) for r in s[cn].liveliness().get("mambo/*/alive/*", timeout=1.0)
                if r.ok is not None}

    tokens = [s["mambo-station"].liveliness().declare_token("mambo/1/alive/ground"),
              s["mambo-observer"].liveliness().declare_token("mambo/1/alive/observer"),
              s["mallory"].liveliness().declare_token("mambo/1/alive/mallory")]
    try:
        assert wait_for(lambda: "mambo/1/alive/ground" in alive("mambo-observer"), 15)
        assert wait_for(lambda: "mambo/1/alive/ground" in alive("mambo-drone"), 15)
        # a session answers its own token locally; nothing of the others reaches mallory
        assert alive("mallory") <= {"mambo/1/alive/mallory"}
        seen = alive("mambo-drone")
        assert "mambo/1/alive/observer" not in seen and "mambo/1/alive/mallory" not in seen, seen
    finally:
        for t in tokens:
            t.undeclare()


@pytest.mark.soak
def test_real_station_emulator_and_cli_behind_the_acl(acl: dict[str, Any]) -> None:
    """``groundstation run`` (CN mambo-station) and ``drone-emulator run`` (CN mambo-drone)
    as clients of the ACL router: the operator's CLI sees the drone idle with fresh mocap and
    reads its telemetry; the stranger's CLI finds no station and no telemetry."""
    tmp, ep = acl["tmp"], acl["ep"]
    env = env_for(tmp)
    gs_toml = station_toml(tmp / "gs.toml", ep, zenoh_config="mambo-station.json5")
    em = tmp / "emu.toml"
    em.write_text(f'[runtime]\nlisten = []\nconnect = ["{ep}"]\nzenoh_mode = "client"\n'
                  f'command_udp = ""\nzenoh_config = "{tmp}/mambo-drone.json5"\n')
    procs = [Proc("station", [PY, "-m", "groundstation.cli", "run", "--config", str(gs_toml)], env, ROOT),
             Proc("emulator", [PY, "-m", "drone_emulator", "run", "--config", str(em)], env, ROOT)]
    try:
        op = station_toml(tmp / "cli-operator.toml", ep, zenoh_config="mambo-operator.json5")
        mal = station_toml(tmp / "cli-mallory.toml", ep, zenoh_config="mallory.json5")
        t_end = time.monotonic() + 120
        data: Any = None
        while time.monotonic() < t_end:
            r = gs("status", "--config", str(op), "--json", "--timeout", "5", env=env)
            if r.returncode == 0:
                data = json.loads(r.stdout)["data"]
                if data.get("drone_mode") == "idle" and data.get("mocap") == "fresh":
                    break
            for p in procs:
                assert p.p.poll() is None, p.text()
            time.sleep(0.5)
        assert data and data["drone_mode"] == "idle" and data["mocap"] == "fresh", \
            (data, [p.text() for p in procs])
        r = gs("telemetry", "--config", str(op), "--json", "--count", "2", "--source", "drone",
               "--timeout", "20", env=env)
        assert r.returncode == 0 and len(r.stdout.splitlines()) == 2, r.stderr
        r = gs("status", "--config", str(mal), "--json", "--timeout", "3", env=env)
        assert r.returncode != 0 and "Traceback" not in r.stderr
        r = gs("telemetry", "--config", str(mal), "--json", "--count", "1", "--timeout", "5", env=env)
        assert r.returncode != 0 and r.stdout == "" and "Traceback" not in r.stderr
    finally:
        for p in reversed(procs):
            p.stop()


def _readme_block(needle: str) -> str:
    text = (DEPLOY / "README.md").read_text()
    return next(b for b in re.findall(r"```sh\n(.*?)```", text, flags=re.S) if needle in b)


def test_readme_client_certificate_commands(tmp_path: Path) -> None:
    """The README's CA and router recipe (section 3) and its client-certificate recipe
    (section 4), run as written for CN mambo-drone and mambo-observer (and mallory), then
    the ACL router: the observer receives the drone's telemetry, mallory nothing."""
    d = tmp_path / "tls"
    d.mkdir()
    ca_block = _readme_block("openssl req -x509").replace("ROUTER_HOST=192.168.1.10",
                                                          "ROUTER_HOST=127.0.0.1")
    client_block = _readme_block("CN=mambo-observer")

    def sh(script: str) -> None:
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=d,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr

    sh(ca_block)
    for cn in ("mambo-drone", "mambo-observer", "mallory"):
        sh(client_block.replace("CN=mambo-observer", f"CN={cn}"))
        for ext in ("crt", "key"):
            (d / f"client.{ext}").rename(d / f"{cn}.{ext}")
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_session(listen=[ep], mode="router",
                          config_file=deployed("router-acl.json5", d, tmp_path / "r.json5"))
    sessions: dict[str, zenoh.Session] = {}
    try:
        for cn in ("mambo-drone", "mambo-observer", "mallory"):
            sessions[cn] = open_session(connect=[ep], mode="client",
                                        config_file=client_conf(d, tmp_path / f"{cn}.json5", cn))
        obs = Inbox(sessions["mambo-observer"], "mambo/1/telemetry/**")
        mal = Inbox(sessions["mallory"], "mambo/1/telemetry/**")
        assert wait_for(lambda: obs.has(b"t"), 10,
                        lambda: sessions["mambo-drone"].put(TEL_DRONE, b"t"))
        time.sleep(0.5)
        assert mal.got == []
    finally:
        for s in sessions.values():
            s.close()
        router.close()
